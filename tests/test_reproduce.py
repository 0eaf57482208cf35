"""`dsa-mj reproduce`: its plan and report rows, and end to end in smoke mode: every experiment runs,
the report has one row per line of docs/design.md §6 (in its order), and a physical mismatch is not
an error (exit code 0)."""

from __future__ import annotations

import json
import re

import pytest

from dsa_mj.cli import reproduce as rp
from dsa_mj.cli import reproduce_report as report_module
from experiments.common import RunOptions
from experiments.registry import SUITE
from experiments.run import ExperimentRun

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


def test_rows_take_the_checks_that_name_them_and_mark_missing_and_failing():
    experiments, problems = rp.declarations()
    assert not problems
    rows = rp.report_rows(experiments)
    checks = [_check("Tr1 error in motion", False, 1e-8, note="quiet rig"),
              _check("Tr2 error in motion", False, 3e-8, note="quiet rig"),
              _check("Tr1 max speed", True, 0.33), _check("Tr1 x_f - x_c", True)]
    ids = ("error_in_motion", "error_in_motion", "speed_limit", None)
    run = ExperimentRun({"checks": checks, "sim": {}}, ids)
    other = ExperimentRun({"checks": [{**c, "sim": 2 * c["sim"]} for c in checks], "sim": {}}, run.rows)
    built = rp.build_rows(rows, {"fast_positioning": [run, other]}, {"fine_loop": "missing: not yet"})
    by_quantity = {r["quantity"]: r for r in built}
    assert by_quantity["fine loop crossover, phase margin"]["status"] == "missing: not yet"
    assert by_quantity["sensitivity"]["status"] == "missing: not yet"
    motion = by_quantity["error in motion"]
    assert motion["passed"] is False and motion["status"] == "differs (1)"  # the first row that differs
    assert motion["sim"] == ("Tr1 error in motion: 15.0 nm (10.0-20.0 nm) [0/2 pass]<br>"
                             "Tr2 error in motion: 45.0 nm (30.0-60.0 nm) [0/2 pass]")
    # the checks that differ, with their tolerance; the row's declared reason, then the checks' shared
    # note, each stated once
    [reason] = [r.reason for r in SUITE["fast_positioning"].rows if r.id == "error_in_motion"]
    assert motion["why"] == ("Tr1 error in motion: 15.0 nm (10.0-20.0 nm) (paper 1000 mm; tolerance x), "
                             "fails on 2/2 seeds; Tr2 error in motion: 45.0 nm (30.0-60.0 nm) (paper "
                             f"1000 mm; tolerance x), fails on 2/2 seeds. Why: {reason}; quiet rig")
    speed = by_quantity["speed limit"]
    assert speed["passed"] is True and speed["status"] == "agrees" and speed["why"] == ""
    assert speed["sim"] == "Tr1 max speed: 495 mm (330-660 mm) [2/2 pass]"  # metres: n, u or m
    # the check with no row id feeds no row; rows whose experiment gave no result say so
    assert by_quantity["Tr1/Tr2 x_f - x_c"]["passed"] is None
    assert by_quantity["FRF fit"]["passed"] is None
    assert len(built) == len(rows)


def test_a_reason_two_rows_share_is_stated_once_and_the_terminal_report_leads_with_the_summary(tmp_path):
    """Table 2's and the error-in-motion row share their declared reason: the second row refers to
    the first ("as in (1)"); a check's note that repeats is said once too. On the terminal: the
    summary line first, each row's values one per line in its column, the reasons numbered."""
    experiments, _ = rp.declarations()
    rows = rp.report_rows(experiments)
    checks = [_check("Table 2: Tr1 +-10 nm settling", False, 7e-3, note="quiet rig"),
              _check("Tr1 error in motion", False, 3e-8, note="quiet rig"),
              _check("Tr2 error in motion", False, 2e-8, note="quiet rig"),
              _check("Tr1 max speed", True, 0.33)]
    run = ExperimentRun({"checks": checks, "sim": {}}, ("table2", "error_in_motion", "error_in_motion",
                                                        "speed_limit"))
    by_quantity = {r["quantity"]: r for r in rp.build_rows(rows, {"fast_positioning": [run]}, {})}
    table2, motion = by_quantity["Table 2"], by_quantity["error in motion"]
    [reason] = {r.reason for r in SUITE["fast_positioning"].rows if r.id in ("table2", "error_in_motion")}
    assert table2["status"] == "differs (1)" and motion["status"] == "differs (2)"
    assert table2["why"].endswith(f"Why: {reason}; quiet rig")
    assert motion["why"] == ("Tr1 error in motion: 30.0 nm (paper 1000 mm; tolerance x); "
                             "Tr2 error in motion: 20.0 nm (paper 1000 mm; tolerance x). Why: as in (1)")
    # one label per line: the row's own label is not repeated in front of its checks' names
    assert table2["sim"] == "Tr1 +-10 nm settling: 7.00 mm"  # (the helper's checks are in metres)
    assert table2["why"].startswith("Tr1 +-10 nm settling: 7.00 mm (paper 1000 mm")
    built = [table2, motion, by_quantity["speed limit"]]
    text = report_module.terminal_report(tmp_path, built, {}, [0], 1.0).splitlines()
    assert text[0] == "dsa-mj: paper vs simulation: 1 row agrees, 2 differ: Table 2, error in motion."
    header = next(i for i, line in enumerate(text) if line.startswith("quantity"))
    column = text[header].index("simulated")
    assert text[header + 3][column:] == "Tr1 error in motion: 30.0 nm"  # its row's first value
    assert text[header + 4] == " " * column + "Tr2 error in motion: 20.0 nm"  # the next, in the column
    why = text.index("Why rows differ:")
    assert text[why + 1].startswith("1. Table 2: Tr1 +-10 nm")
    assert "2. error in motion: " in "\n".join(text[why:])
    assert "Table 2: Table 2" not in "\n".join(text)
    assert re.sub(r"\s+", " ", " ".join(text)).count(reason[:40]) == 1  # the long reason once (wrapped)


def test_a_factor_tolerance_is_printed_as_the_ratio_beside_it():
    """A check held within a factor of the paper's value says how far off it is, as a ratio, with the
    tolerance beside it (not the tolerance alone)."""
    from experiments.common import factor_tolerance, tolerance_factor

    experiments, _ = rp.declarations()
    rows = rp.report_rows(experiments)
    tol = factor_tolerance(10**0.5)
    assert tol == "within 3.16x either way"
    assert tolerance_factor(tol) == 3.16 and tolerance_factor("x") is None
    runs = [ExperimentRun({"checks": [{**_check("Tr1 error in motion", False, sim), "paper": 500e-9,
                                       "tolerance": tol}], "sim": {}}, ("error_in_motion",))
            for sim in (25e-9, 27.5e-9, 30e-9)]
    built = {r["quantity"]: r for r in rp.build_rows(rows, {"fast_positioning": runs}, {})}
    # 500 / 27.5 = 18.18 (median), 500 / 30 = 16.7, 500 / 25 = 20.0
    assert built["error in motion"]["why"].startswith(
        "Tr1 error in motion: 27.5 nm (25.0-30.0 nm), 18.2x (16.7-20.0x) below the paper's 500 nm (tolerance "
        "3.16x), fails on 3/3 seeds. Why: ")
    above = ExperimentRun({"checks": [{**_check("Tr1 error in motion", False, 5e-6), "paper": 500e-9,
                                       "tolerance": tol}], "sim": {}}, ("error_in_motion",))
    built = {r["quantity"]: r for r in rp.build_rows(rows, {"fast_positioning": [above]}, {})}
    assert built["error in motion"]["why"].startswith(
        "Tr1 error in motion: 5.00 um, 10.0x above the paper's 500 nm (tolerance 3.16x). Why: ")


def test_not_evaluated_checks_show_as_such_in_the_report_and_the_terminal_table():
    from experiments.run import format_checks

    experiments, _ = rp.declarations()
    rows = rp.report_rows(experiments)
    checks = [_check("Tr1 error in motion", None), _check("Tr1 max speed", None, 0.33),
              _check("Tr2 max speed", True, 0.34)]
    run = ExperimentRun({"checks": checks, "sim": {}}, ("error_in_motion", "speed_limit", "speed_limit"))
    by_quantity = {r["quantity"]: r for r in rp.build_rows(rows, {"fast_positioning": [run]}, {})}
    motion, speed = by_quantity["error in motion"], by_quantity["speed limit"]
    # every check of the row not evaluated: neither agrees nor differs
    assert motion["passed"] is None and motion["status"] == "not evaluated"
    assert motion["sim"] == "Tr1 error in motion: not evaluated"
    # a row with one evaluated check is judged on it alone
    assert speed["passed"] is True and speed["status"] == "agrees"
    assert speed["sim"] == "Tr1 max speed: not evaluated<br>Tr2 max speed: 340 mm"
    assert "1 not evaluated: error in motion" in report_module.summary([motion, speed])
    table = format_checks("fast_positioning", checks)
    verdicts = [line.rsplit("  ", 1)[-1].strip() for line in table.splitlines()[2:]]
    assert verdicts == ["not evaluated", "not evaluated", "PASS"]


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
                         "status": problems["fine_loop"], "passed": None, "why": ""}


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
    main = report.split("## Why rows differ")[0]
    table = [line for line in main.splitlines() if line.startswith("| ")][1:]
    assert table == [report_module.table_line(r) for r in expected]
    assert "## Table 2" in report and "## Figures" in report
    check_report_format(report, expected)
    # the README's example output (docs/example_output.py) is the report's own lines, from report.json
    example = _example_output_module().example(tmp_path).splitlines()
    assert example[2] == report.splitlines()[2] and "\n".join(example[4:]) in report
    # a row agrees only if every check feeding it agrees: the Kalman row takes the in-motion estimate too
    kalman = next(r for r in expected if r["quantity"] == "Kalman error on x_c")
    assert "Tr1 Kalman error on x_c in motion: " in kalman["sim"]
    assert "Tr2 Kalman error on x_c at rest: " in kalman["sim"]
    for r in expected:
        counts = [tuple(map(int, m)) for m in re.findall(r"\[(\d+)/(\d+) pass\]", r["sim"])]
        if r["experiment"] in {e.name for e in experiments if e.dynamic}:  # run per seed: [k/n pass]
            assert counts and r["passed"] is all(k == n for k, n in counts), r


def _example_output_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "docs" / "example_output.py"
    spec = importlib.util.spec_from_file_location("example_output", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_report_format(report: str, rows: list[dict]) -> None:
    """What a reader scans: the summary line counts the rows, each differing row has its numbered
    reasons once below, values in human units (no exponents), the figures inline, two screens."""
    lines = report.splitlines()
    assert len(lines) <= 100, len(lines)
    differ = [r["quantity"] for r in rows if r["passed"] is False]
    agree = [r for r in rows if r["passed"] is True]
    assert lines[2] == f"**{len(agree)} rows agree, {len(differ)} differ: {', '.join(differ)}.**", lines[2]
    whys = [line for line in lines if re.match(r"^\d+\. \*\*", line)]
    assert [re.match(r"^\d+\. \*\*(.*?)\*\*", w).group(1) for w in whys] == differ
    for k, r in enumerate([r for r in rows if r["passed"] is False], start=1):
        assert r["status"] == f"differs ({k})" and whys[k - 1].startswith(f"{k}. **{r['quantity']}**: ")
    for text in {c for r in rows for c in re.findall(r"Why: (.*)$", r["why"])}:
        for reason in text.split("; "):
            n = report.count(reason)
            assert n == sum(reason in r["why"] for r in rows), reason  # once per row it explains
    for r in rows:  # each row's reasons once in its own line, and never in its status cell
        for reason in re.findall(r"Why: (.*)$", r["why"]):
            assert r["why"].count(reason) == 1 and reason not in r["status"]
    cells = value_cells(report)
    assert cells and not [c for c in cells if re.search(r"\de[-+]?0", c) or re.search(r"\d{7,}", c)], cells
    assert re.search(r" nm\b", report) and re.search(r" um\b", report) and re.search(r" ms\b", report)
    assert re.search(r"!\[Fig\. 14: [^]]*\]\(fast_positioning/figures/fig14_fast_positioning\.png\)", report)


def value_cells(report: str) -> list[str]:
    """The simulated values of the main table and Table 2."""
    main = report.split("## Why rows differ")[0]
    cells = [line.split(" | ")[2] for line in main.splitlines() if line.startswith("| ")][1:]
    t2 = report.split("## Table 2", 1)[1].split("## Figures", 1)[0]
    for line in t2.splitlines():
        if line.startswith("| ") and not line.startswith(("| quantity", "|---")):
            parts = [c.strip() for c in line.strip("|").split("|")]
            cells += [parts[2], parts[4]]
    return [c for cell in cells for c in cell.split("<br>")]


def test_the_terminal_table_shows_human_units():
    from experiments.run import format_checks

    checks = [{"name": "Tr1 error in motion", "paper": 5e-7, "sim": 2.583e-8, "unit": "m",
               "tolerance": "factor 3.16", "pass": False},
              {"name": "disturbance reduction", "paper": 0.98, "sim": 0.9695, "unit": "-",
               "tolerance": ">= 97.5 %", "pass": False, "kind": "percent"},
              {"name": "settling", "paper": 0.571, "sim": None, "unit": "s", "tolerance": "-", "pass": True}]
    lines = format_checks("fast_positioning", checks).splitlines()
    assert lines[0] == "== fast_positioning =="
    assert lines[1].split() == ["check", "paper", "simulated", "tolerance", "pass"]
    assert lines[2].startswith("Tr1 error in motion ") and " 500 nm " in lines[2] and " 25.8 nm " in lines[2]
    assert " 98.0 % " in lines[3] and " 97.0 % " in lines[3] and lines[3].endswith("FAIL")
    assert " 571 ms " in lines[4] and lines[4].endswith("PASS")
    assert not re.search(r"\de-0", "\n".join(lines))


def test_a_stopped_run_is_reported_as_stopped_not_as_a_pass(tmp_path, monkeypatch):
    """A job whose loop run stopped early (experiments.run.ExperimentStopped) is an outcome with its
    result ("stopped", checks not evaluated) and its line; its rows read "not evaluated (stopped)"
    and reproduce's exit code is 1."""
    from experiments.run import ExperimentStopped, unevaluated_checks

    checks = unevaluated_checks(SUITE["fast_positioning"])
    result = {"status": "stopped", "checks": checks, "sim": {}, "stopped": {"tr1": "fine actuator at its end "
                                                                                   "stop at tick 1051"}}
    run = ExperimentRun(result, tuple(r.id for r in SUITE["fast_positioning"].rows))

    def stopped(name, options):
        raise ExperimentStopped("[fast_positioning] tr1 stopped: fine actuator at its end stop", run,
                                tmp_path)

    monkeypatch.setattr(rp, "execute_experiment", stopped)
    job = rp.Job("fast_positioning", 0, tmp_path, "off")
    outcome = rp.execute_job(job, RunOptions(out=tmp_path, quiet=True))
    assert outcome.run is run and outcome.error is None and outcome.status.startswith("STOPPED [fast_pos")
    experiments, _ = rp.declarations()
    rows = [r for r in rp.build_rows(rp.report_rows(experiments), {"fast_positioning": [run]}, {})
            if r["experiment"] == "fast_positioning"]
    assert rows and all(r["status"] == "not evaluated (stopped)" and r["passed"] is None for r in rows)
