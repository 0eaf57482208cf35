"""Print the README's example of ``dsa-mj reproduce``'s output, generated from a reproduction.

    dsa-mj reproduce --seeds 0 1 2 3 4        # writes runs/report.md and runs/report.json
    python3 docs/example_output.py runs        # the summary line, the table and the reasons (markdown)

The lines are report.md's own (dsa_mj.cli.reproduce_report.rows_section), rebuilt from the rows
report.json holds, so a README snippet pasted from this output says what the run said.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def example(out: Path) -> str:
    """The summary line and the rows section of OUT/report.json, as report.md writes them."""
    from dsa_mj.cli.reproduce_report import rows_section

    data = json.loads((Path(out) / "report.json").read_text())
    head, body = rows_section(data["rows"])
    seeds = ", ".join(map(str, data["seeds"]))
    return "\n".join([f"`dsa-mj reproduce --seeds {' '.join(map(str, data['seeds']))}` (seeds {seeds}):", "",
                      head, "", *body]).rstrip() + "\n"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python3 docs/example_output.py OUT   (OUT: the folder of a dsa-mj reproduce run)",
              file=sys.stderr)
        return 2
    if not (Path(argv[0]) / "report.json").is_file():
        print(f"example_output: {argv[0]}/report.json not found: run `dsa-mj reproduce --out {argv[0]}` "
              "first", file=sys.stderr)
        return 2
    sys.stdout.write(example(Path(argv[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
