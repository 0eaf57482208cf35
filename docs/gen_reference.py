"""The documentation site's generated reference pages, made from the code at every build (an mkdocs hook,
named in mkdocs.yml), so none of them is committed and none can go stale:

- reference/commands.md: every ``dsa-mj`` command and option, from the argparse parsers of
  dsa_mj/cli/main.py (``parser()``), walked to the last sub-command;
- reference/configuration.md: every RigParams key with its default, range, unit and doc, from the field
  metadata of dsa_mj/params.py (defaults read from models/dsa.xml);
- reference/protocol.md: hw/PROTOCOL.md, the frame protocol, as the repository holds it.

    python docs/gen_reference.py commands        # print one page (commands, configuration, protocol)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: the help texts are laid out for this width, whatever the terminal that builds the site
COLUMNS = "100"


def subcommands(parser: argparse.ArgumentParser, path: str) -> list[tuple[str, argparse.ArgumentParser]]:
    """(command path, parser) of ``parser`` and every sub-command below it, depth first."""
    out = [(path, parser)]
    for action in parser._actions:  # argparse keeps its sub-parsers only here
        if isinstance(action.choices, dict) and action.nargs == argparse.PARSER:
            for name, sub in action.choices.items():
                out += subcommands(sub, f"{path} {name}")
    return out


def _cell(text: object) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def option_rows(parser: argparse.ArgumentParser) -> list[tuple[str, str]]:
    """(argument, help) of each of ``parser``'s own arguments (not its sub-commands); the help says the
    default where argparse holds one the help does not name."""
    rows = []
    for a in parser._actions:
        if "--help" in a.option_strings or a.nargs == argparse.PARSER:
            continue
        name = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.dest}`"
        if a.choices is not None:
            name += " {" + ", ".join(str(c) for c in a.choices) + "}"
        elif a.nargs != 0:
            metavar = a.metavar or (a.dest.upper() if a.option_strings else "")
            name += f" {metavar}" if metavar else ""
        text = (a.help or "") % {**vars(a), "prog": parser.prog} if a.help else ""
        if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and "default" not in text:
            text += f" (default {a.default})"
        rows.append((name, _cell(text)))
    return rows


def commands_page() -> str:
    from dsa_mj.cli.main import parser

    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = COLUMNS
    try:
        top, _ = parser()
        lines = ["# Commands", "",
                 "Generated from the argparse parsers of `dsa_mj/cli/main.py` when the site is built: every",
                 "command and option that `dsa-mj ... --help` lists. `python -m experiments.NAME [OPTIONS]`",
                 "is `dsa-mj run NAME [OPTIONS]`.",
                 "Exit codes: [Stopping and failures](../manual/stopping.md).",
                 ""]
        for path, p in subcommands(top, "dsa-mj"):
            lines += [f"## `{path}`", ""]
            if p.description:
                lines += [" ".join(p.description.split()), ""]
            lines += ["```text", p.format_usage().strip(), "```", ""]
            rows = option_rows(p)
            if rows:
                lines += ["| argument | what |", "|---|---|"]
                lines += [f"| {n} | {h} |" for n, h in rows]
                lines.append("")
        return "\n".join(lines)
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved


def _number(v: float) -> str:
    return f"{v:.6g}"


def configuration_rows() -> list[tuple[str, str, str, str, str]]:
    """(TOML key, default, range, unit, doc) of every RigParams field, groups in declaration order."""
    from dsa_mj.params import RigParams

    default = RigParams.default()
    rows = []

    def walk(obj: object, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
                continue
            meta = f.metadata
            lo, hi = meta.get("range", (None, None))
            span = "" if lo is None else f"{_number(lo)} .. {_number(hi)}"
            doc = meta.get("doc") or ""
            if not doc and "xml" in meta:
                kind, name, attribute = meta["xml"]
                doc = f"models/dsa.xml: {kind} `{name}`, `{attribute}`" if name else \
                    f"models/dsa.xml: `{kind}` `{attribute}`"
            shown = f'"{value}"' if isinstance(value, str) else _number(value)
            rows.append((f"{prefix}{f.name}", shown, span, meta.get("unit", ""), doc))

    walk(default, "")
    return rows


def configuration_page() -> str:
    from dsa_mj import params

    lines = ["# The configuration", "",
             "Every key a `--config FILE` (TOML) may set, generated from the field metadata of",
             "`dsa_mj/params.py` when the site is built. Defaults are read from `models/dsa.xml` (each",
             "value's source is the comment beside it there); SI units throughout. A value outside its",
             "range, an unknown key or values that contradict each other are refused in one line naming",
             "the key (exit code 2).", "",
             "Top-level keys stand at the top of the file; the others in their table, e.g. `[frame]` then",
             "`m_kg = 50.0`, or all of them inside one `[rig]` table. Every parameter with its default:",
             "", "```sh",
             'python -c "from dsa_mj.params import RigParams; print(RigParams.default().to_toml())"',
             "```", ""]
    docs = {f.name: f.default_factory.__doc__ for f in dataclasses.fields(params.RigParams)
            if f.default_factory is not dataclasses.MISSING}
    group = None
    for key, default, span, unit, doc in configuration_rows():
        here = key.split(".")[0] if "." in key else ""
        if here != group:
            group = here
            title = f"`[{here}]`" if here else "Top level"
            about = " ".join((docs.get(here) or params.RigParams.__doc__).split())
            lines += ["", f"## {title}", "", about, "",
                      "| key | default | range | unit | what (or where models/dsa.xml holds it) |",
                      "|---|---|---|---|---|"]
        lines.append(f"| `{key}` | {default} | {span} | {unit} | {_cell(doc)} |")
    return "\n".join([*lines, ""])


def protocol_page() -> str:
    text = (ROOT / "hw" / "PROTOCOL.md").read_text()
    note = ("*This page is `hw/PROTOCOL.md`, the specification the implementation (`hw/protocol.py`) "
            "follows, copied in when the site is built.*\n\n")
    head, _, rest = text.partition("\n")
    return f"{head}\n\n{note}{rest.lstrip()}"


PAGES = {
    "reference/commands.md": commands_page,
    "reference/configuration.md": configuration_page,
    "reference/protocol.md": protocol_page,
}


def on_files(files, config):
    """mkdocs hook: add the generated pages to the site's files."""
    from mkdocs.structure.files import File

    for uri, make in PAGES.items():
        files.append(File.generated(config, uri, content=make()))
    return files


#: a Sphinx role in a docstring (":class:`RigConfig`"), which mkdocstrings leaves as text before the code
SPHINX_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|exc|obj):(?=<code)")


def on_page_content(html, page, config, files):
    """mkdocs hook: drop the Sphinx roles of the docstrings the API page renders (their names stay code)."""
    return SPHINX_ROLE.sub("", html)


def main(argv: list[str]) -> int:
    names = {Path(uri).stem: make for uri, make in PAGES.items()}
    if len(argv) != 1 or argv[0] not in names:
        print(f"usage: python docs/gen_reference.py {{{','.join(names)}}}", file=sys.stderr)
        return 2
    print(names[argv[0]]())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
