"""The manual's Python example of the loop (docs/manual/running.md, "The loop from Python", which the
README points to) runs as written, and does what it says."""

from __future__ import annotations

import re
from pathlib import Path

PAGE = Path(__file__).resolve().parent.parent / "docs" / "manual" / "running.md"


def test_readme_example_runs_and_tracks():
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], "docs/manual/running.md", "exec"), namespace)
    result = namespace["result"]
    assert result.completed
    # the PID alone tracks a 50 um move in 20 ms to well below a micrometre, and holds after it
    assert abs(result["e"]).max() < 1e-6
    assert abs(result["e"][-200:]).max() < 1e-8
