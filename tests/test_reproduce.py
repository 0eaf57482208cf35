"""`dsa-mj reproduce` end to end in smoke mode: every experiment runs, the report has one row per
line of DESIGN section 6, and a physical mismatch is not an error (exit code 0)."""

from __future__ import annotations

import json

from experiments.common import RunOptions
from experiments.reproduce import ROWS, reproduce


def test_reproduce_smoke_writes_the_report(tmp_path):
    code = reproduce(RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True), seeds=[0, 1])
    assert code == 0
    report = (tmp_path / "report.md").read_text()
    for quantity, paper, _, _ in ROWS:
        assert f"| {quantity} | {paper} |" in report
    data = json.loads((tmp_path / "report.json").read_text())
    assert data  # machine-readable twin of the table
    assert (tmp_path / "seeds" / "seed_1" / "fast_positioning" / "result.json").exists()
