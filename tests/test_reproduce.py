"""`dsa-mj reproduce`: its plan and report rows, and end to end in smoke mode: every experiment runs,
the report has one row per line of DESIGN section 6 (in its order), and a physical mismatch is not
an error (exit code 0)."""

from __future__ import annotations

import json
import math

import pytest

from experiments import reproduce as rp
from experiments.common import ExperimentRun, RunOptions
from experiments.registry import SUITE

# The report's rows before the checks carried row ids: (quantity, paper, experiment, substrings of
# the names of the checks the row took, lower case; "" took every check). The end-to-end test holds
# the report built from row ids to the one these rules build from the same results, row for row.
LEGACY_ROWS = (
    ("fine loop crossover, phase margin", "1 kHz, 48 deg", "fine_loop", ("crossover", "phase margin")),
    ("sensitivity", "< -60 dB to 40 Hz, < -40 dB to 80 Hz", "fine_loop", ("sensitivity", "|s|")),
    ("observability (10)", "det = k^2/m_f^2", "design", ("observab",)),
    ("FRF fit", "Table 1; 240 Hz and ~6 kHz modes", "frequency_response", ("fit ", "mode")),
    ("friction histogram", "7.7-40.2 N, 19.0, 6.1 N", "friction", ("",)),
    ("open-loop x_f", "+-130 nm, < 80 Hz", "floor_disturbance", ("",)),
    ("static precision", "+-2.5 nm pp; u_c flat at rest", "fast_positioning",
     ("static precision", "u_c flat", "hunting")),
    ("disturbance reduction", "98 %", "fast_positioning", ("disturbance reduction",)),
    ("Tr3 error in motion", "< +-100 nm, both", "control_comparison", ("error in motion",)),
    ("Tr3 x_f - x_c", "SMC ~80 % smaller; lead-lag near +-1 mm", "control_comparison",
     ("reduction", "lead-lag (near", "run completes")),
    ("Tr1/Tr2 x_f - x_c", "well inside +-1 mm, no end-stop contact", "fast_positioning",
     ("x_f - x_c", "end-stop")),
    ("Table 2", "Tr1 11 / 571 ms, Tr2 0 / 45 ms", "fast_positioning", ("table 2", "fig. 16")),
    ("error in motion", "~+-500 nm", "fast_positioning", ("error in motion",)),
    ("Kalman error on x_c", "sub-um static, tens of um in motion", "fast_positioning", ("kalman",)),
    ("speed limit", "0.33 / 0.34 m/s < 0.40 m/s", "fast_positioning", ("max speed",)),
)


def _check(name: str, passed: bool, sim=1.0, note: str = "") -> dict:
    return {"name": name, "paper": 1.0, "sim": sim, "unit": "m", "tolerance": "x", "pass": passed,
            **({"note": note} if note else {})}


def test_spread_formats_one_value_or_the_median_and_range():
    assert rp.spread([2.0]) == "2"
    assert rp.spread([1.0, 3.0, 2.0]) == "2 (1..3)"
    assert rp.spread([1.0, math.nan]) == "1 (1..1, 1 nan)"


def test_rows_take_the_checks_that_name_them_and_mark_missing_and_failing():
    experiments, problems = rp.declarations()
    assert not problems
    rows = rp.report_rows(experiments)
    checks = [_check("Tr1 error in motion", False, 1e-8, note="quiet rig"),
              _check("Tr1 max speed", True, 0.33), _check("Tr1 x_f - x_c", True)]
    run = ExperimentRun({"checks": checks, "sim": {}}, ("error_in_motion", "speed_limit", None))
    built = rp.build_rows(rows, {"fast_positioning": [run, run]}, {"fine_loop": "missing: not yet"})
    by_quantity = {r["quantity"]: r for r in built}
    assert by_quantity["fine loop crossover, phase margin"]["status"] == "missing: not yet"
    assert by_quantity["sensitivity"]["status"] == "missing: not yet"
    motion = by_quantity["error in motion"]
    assert motion["passed"] is False and "fails on 2/2 seeds; quiet rig" in motion["status"]
    assert motion["sim"] == "Tr1 error in motion: 1e-08 (1e-08..1e-08) m [0/2 pass]"
    speed = by_quantity["speed limit"]
    assert speed["passed"] is True and speed["sim"] == "Tr1 max speed: 0.33 (0.33..0.33) m [2/2 pass]"
    # the check with no row id feeds no row; rows whose experiment gave no result say so
    assert by_quantity["Tr1/Tr2 x_f - x_c"]["passed"] is None
    assert by_quantity["FRF fit"]["passed"] is None
    assert len(built) == len(rows)


def test_report_rows_follow_design_section_6_and_each_id_is_declared_once():
    experiments, _ = rp.declarations()
    rows = rp.report_rows(experiments)
    ids = [r.id for _, r in rows]
    assert len(ids) == len(set(ids))
    assert set(rp.REPORT_ORDER) <= set(ids) and len(rp.REPORT_ORDER) == len(set(rp.REPORT_ORDER))
    assert [(e, r.quantity, r.paper) for e, r in rows] == [(e, q, p) for q, p, e, _ in LEGACY_ROWS]


def test_an_experiment_without_a_declaration_is_reported_as_missing(monkeypatch):
    monkeypatch.setattr(SUITE, "available", lambda name: name != "fine_loop")
    experiments, problems = rp.declarations()
    assert "fine_loop" not in [e.name for e in experiments]
    assert problems == {"fine_loop": "missing: experiments/fine_loop.py is not written yet"}
    built = rp.build_rows(rp.report_rows(experiments), {}, problems)
    assert built[-1] == {"quantity": "fine_loop", "paper": "-", "experiment": "fine_loop", "sim": "-",
                         "status": problems["fine_loop"], "passed": None}


def test_studies_are_not_part_of_the_reproduction():
    studies = [e.name for e in SUITE if e.study]
    assert studies  # fastest_move
    experiments, problems = rp.declarations()
    assert not problems and not set(studies) & {e.name for e in experiments}
    assert [e.name for e in experiments] == [n for n in SUITE.names() if n not in studies]


def test_reproduce_refuses_a_move_file(tmp_path):
    with pytest.raises(SystemExit, match="--trajectory FILE"):
        rp.reproduce(RunOptions(smoke=True, out=tmp_path, quiet=True, trajectory=tmp_path / "m.toml"), [0])


def test_plan_runs_dynamic_experiments_per_seed(tmp_path):
    experiments = [e for e in rp.declarations()[0] if e.name != "fine_loop"]
    jobs = rp.plan(RunOptions(seed=0, out=tmp_path, rerun="save"), [0, 3], experiments)
    names = [(j.name, j.seed) for j in jobs]
    assert ("fine_loop", 0) not in names
    for e in experiments:
        assert names.count((e.name, 0)) == 1
        assert names.count((e.name, 3)) == (1 if e.dynamic else 0)
    extra = [j for j in jobs if j.seed == 3]
    assert extra and all(j.rerun == "off" and j.out == tmp_path / "seeds" / "seed_3" for j in extra)
    assert all(j.rerun == "save" and j.out == tmp_path for j in jobs if j.seed == 0)


def test_observability_row_is_computed_from_the_design():
    from dsa_mj.params import RigParams

    run = rp.observability_checks()
    checks = run.result["checks"]
    assert all(c["pass"] for c in checks) and set(run.rows) == {"observability"}
    rig = RigParams.default()
    k, m_f = rig.fine.k_N_per_m, rig.fine.m_f_kg  # (10) in closed form from the rig's own values
    assert checks[0]["sim"] == pytest.approx(k**2 / m_f**2, rel=1e-9)
    rows = {r["quantity"]: r for r in rp.build_rows(rp.report_rows([]), {rp.DESIGN: [run]}, {})}
    assert rows["observability (10)"]["passed"] is True


def _legacy_runs(result: dict, experiment: str) -> ExperimentRun:
    """The result with each check's row found by the legacy substring rules (at most one each)."""
    by_quantity = {r.quantity: r.id for _, r in rp.report_rows(list(SUITE))}
    rows = []
    for c in result["checks"]:
        name = c["name"].lower()
        hits = [q for q, _, e, keys in LEGACY_ROWS if e == experiment and any(k in name for k in keys)]
        assert len(hits) <= 1, (c["name"], hits)
        rows.append(by_quantity[hits[0]] if hits else None)
    return ExperimentRun(result, tuple(rows))


def test_reproduce_smoke_writes_the_report_row_for_row(tmp_path):
    seeds = [0, 1]
    code = rp.reproduce(RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True), seeds=seeds)
    assert code == 0
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["seeds"] == seeds
    # the same rows, with the same content, as the substring rules give from the results on disk
    results = {rp.DESIGN: [rp.observability_checks()]}
    experiments, _ = rp.declarations()
    for e in experiments:
        folders = [tmp_path] + ([tmp_path / "seeds" / f"seed_{s}" for s in seeds[1:]] if e.dynamic else [])
        results[e.name] = [_legacy_runs(json.loads((f / e.name / "result.json").read_text()), e.name)
                           for f in folders]
    expected = rp.build_rows(rp.report_rows(experiments), results, {})
    assert not any((tmp_path / e.name).exists() for e in SUITE if e.study)  # studies are not run
    assert data["rows"] == expected
    assert all(r["passed"] is not None for r in expected)  # every row found its checks
    report = (tmp_path / "report.md").read_text()
    table = [line for line in report.split("## Table 2")[0].splitlines() if line.startswith("| ")][1:]
    assert table == [f"| {r['quantity']} | {r['paper']} | {r['sim']} | {r['status']} |" for r in expected]
    assert "## Table 2" in report and "## Figures" in report
