"""`dsa-mj sweep`: the spec is validated before anything runs, tasks are seeded and stable, results
survive interruptions, runs on dask give the figures of sequential runs, a cluster of separate
scheduler and worker processes works. Smoke runs, a handful of tasks."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest

from dsa_mj.cli.main import main
from dsa_mj.params import ConfigError, RigParams
from dsa_mj.runtime.interrupts import request_stop, requested_signal
from dsa_mj.sweep import store as sweep_store
from dsa_mj.sweep.report import claims
from dsa_mj.sweep.run import INTERRUPTED, STOPPED, execute_task, plan, run_sweep
from dsa_mj.sweep.spec import load_spec, parse_spec
from experiments.common import RunOptions
from experiments.registry import SUITE
from experiments.run import run_experiment

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
TIMEOUT_S = 60.0  # any one wait for a subprocess; far above what they take


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


BASE = {"experiment": "floor_disturbance", "smoke": True, "seeds": [0]}


@pytest.mark.parametrize("change, message", [
    ({"seed": 1}, "unknown key 'seed'"),
    ({"experiment": "fast"}, "'experiment' = 'fast' is not an experiment; choose one of: "),
    ({"grid": {"fine.k": [1.0]}}, "[grid] 'fine.k': unknown rig parameter; allowed: fine.m_lens_kg"),
    ({"grid": {"fine": {"k_N_per_m": [36.0, 1e5]}}},
     "[grid] 'fine.k_N_per_m' = 100000: 'fine.k_N_per_m' = 100000.0 is outside the allowed range [0, 10000] "
     "N/m"),
    ({"random": {"floor.rms_m": {"logscale": [0.5, 1e6]}}},
     "'floor.rms_m' = 1e+06 x nominal: 'floor.rms_m' = 0.024 is outside the allowed range [0, 0.001] m"),
    ({"random": {"fine.k_N_per_m": {"normal": [1.0, 2.0]}}}, "expected one of { uniform | loguniform"),
    ({"random": {"fine.k_N_per_m": {"uniform": [2.0, 1.0]}}}, "low 2 > high 1"),
    ({"random": {"friction.*_N": {"uniform": [1.0, 2.0]}}}, "takes only { scale = ... }"),
    ({"random": {"friction.knots": {"uniform": [2, 10]}}}, "'friction.knots' is an integer parameter"),
    ({"grid": {"frame.m_kg": [5.0]}, "random": {"frame.*": {"scale": [1.0, 2.0]}}},
     "'frame.m_kg' is swept twice"),
    ({"seeds": {"start": 5, "stop": 5}}, "{ start = A, stop = B }"),
    ({"seeds": [1, 1]}, "lists a seed twice"),
    ({"design": "both"}, "'design' = 'both'; choose one of: nominal, rig"),
])
def test_spec_refuses_bad_input_with_the_key_and_range(change, message):
    with pytest.raises(ConfigError) as e:
        parse_spec({**BASE, **change}, name="s.toml")
    assert message in str(e.value)


def test_a_failed_rows_columns_are_an_ok_rows_but_the_figures_and_checks(tmp_path):
    """A task that could not run at all (failed_row), one whose run raised and one that ran: the same
    columns in the same order, the ok row then adds the run's figures, checks and report rows."""
    from dsa_mj.sweep.run import failed_row

    # K_af = 1 V/N: a rig no fine loop can be designed for, so the run raises (an unrealisable
    # friction law, used here before, is refused when the spec is loaded)
    spec = parse_spec({**BASE, "experiment": "sliding_mode", "design": "rig",
                       "grid": {"fine.K_af_N_per_V": [0.0259, 1.0]}}, "s.toml")
    good, bad = spec.tasks()
    ok, raised, lost = execute_task(good, keep_dir=str(tmp_path)), execute_task(bad), failed_row(bad, "died")
    assert ok["status"] == "ok" and raised["status"] == "failed" and lost["status"] == "failed"
    assert list(lost) == list(raised) == list(ok)[: len(lost)]
    assert lost["worker"] is None and raised["worker"] and lost["error"] == "died"
    result = json.loads((tmp_path / good.task_id / "sliding_mode" / "result.json").read_text())
    assert not (tmp_path / good.task_id / "sliding_mode" / "figures").exists()  # a sweep draws none
    rest = [*sweep_store.sim_columns(result["sim"]), *(f"check.{c['name']}" for c in result["checks"]),
            *sweep_store.row_columns(result["checks"])]
    assert list(ok)[len(lost):] == rest


def test_a_study_is_refused_before_anything_runs(tmp_path, capsys):
    spec = write(tmp_path / "study.toml", 'experiment = "fastest_move"\nsmoke = true\nseeds = [0, 1]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("dsa-mj: study.toml: fastest_move is a study, not an experiment a sweep runs")
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_bad_spec_before_anything_runs(tmp_path, capsys):
    spec = write(tmp_path / "bad.toml", 'experiment = "fast_positioning"\nseeds = [0]\n[grid]\n'
                 '"frame.m_kg" = [5.0, 2e4]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dsa-mj: bad.toml: [grid] 'frame.m_kg' = 20000: 'frame.m_kg' = 20000.0 is outside the "
                   "allowed range [0.1, 10000] kg"]
    assert not (tmp_path / "out").exists()


def test_tasks_are_seeded_stable_and_set_the_rig():
    data = {"experiment": "fast_positioning", "seeds": [3, 4], "grid": {"fine.k_N_per_m": [36.0, 48.0]},
            "random": {"friction.*_N": {"logscale": [0.5, 2.0]}, "frame.m_kg": {"uniform": [5.0, 50.0]}}}
    tasks = parse_spec(data).tasks()
    assert len(tasks) == 4 and len({t.task_id for t in tasks}) == 4
    assert [t.task_id for t in parse_spec(data).tasks()] == [t.task_id for t in tasks]  # stable
    nominal = RigParams.default()
    for t in tasks:
        v = dict(t.values)
        assert t.rig.fine.k_N_per_m == v["fine.k_N_per_m"]
        assert t.rig.frame.m_kg == v["frame.m_kg"] and 5.0 <= v["frame.m_kg"] <= 50.0
        f = v["friction.*_N"]
        assert 0.5 <= f <= 2.0
        for name in ("min_N", "max_N", "mean_N", "std_N"):
            assert getattr(t.rig.friction, name) == f * getattr(nominal.friction, name)
        assert t.design_rig == nominal  # design = "nominal" by default
    # one draw per seed, shared by the grid points; independent of the other random keys
    by_seed = {}
    for t in tasks:
        by_seed.setdefault(t.seed, set()).add(dict(t.values)["frame.m_kg"])
    assert all(len(s) == 1 for s in by_seed.values()) and by_seed[3] != by_seed[4]
    alone = parse_spec({**data, "random": {"frame.m_kg": {"uniform": [5.0, 50.0]}}}).tasks()
    assert [dict(t.values)["frame.m_kg"] for t in alone] == [dict(t.values)["frame.m_kg"] for t in tasks]
    rig_design = parse_spec({**data, "design": "rig"}).tasks()
    assert all(t.design_rig == t.rig for t in rig_design)
    assert {t.task_id for t in rig_design}.isdisjoint(t.task_id for t in tasks)


def test_a_tasks_label_names_its_grid_cell_and_swept_values_in_their_units():
    data = {"experiment": "fast_positioning", "seeds": [3, 4], "grid": {"fine.k_N_per_m": [36.0, 48.0]},
            "random": {"friction.*_N": {"logscale": [0.5, 2.0]}, "frame.m_kg": {"uniform": [5.0, 50.0]}}}
    tasks = parse_spec(data).tasks()
    f, m = (dict(tasks[3].values)[k] for k in ("friction.*_N", "frame.m_kg"))
    assert tasks[3].label() == (f"cell 2/2: fine.k_N_per_m=48.0 N/m, seed 4 (friction.*_N=x{f:.3g}, "
                                f"frame.m_kg={m:.3g} kg)")
    assert len({t.label() for t in tasks}) == len(tasks)  # a label names one task
    floor = parse_spec({**BASE, "grid": {"floor.rms_m": [2e-8, 3e-8]}}).tasks()
    assert [t.label() for t in floor] == ["cell 1/2: floor.rms_m=20.0 nm, seed 0",
                                          "cell 2/2: floor.rms_m=30.0 nm, seed 0"]
    assert parse_spec(BASE).tasks()[0].label() == "seed 0"  # no swept key


def test_sweep_help_explains_the_spec_files_keys(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = capsys.readouterr().out
    for key in ("experiment =", "seeds =", "design =", "record =", "config =", "[grid]", "[random]", "scale",
                "loguniform", "results.parquet"):
        assert key in text, key
    assert not re.search(r"see \S+\.py", text)  # no pointer to a file instead of an explanation


def test_figure_pages_stay_readable():
    from dsa_mj.sweep.report import DPI, PAGE_ROWS, PANEL_IN, SENSITIVITY_COLUMNS, page_names

    assert page_names("sensitivity", 19, SENSITIVITY_COLUMNS) == ["sensitivity.png"]
    per_page = SENSITIVITY_COLUMNS * PAGE_ROWS
    assert page_names("sensitivity", per_page + 1, SENSITIVITY_COLUMNS) == ["sensitivity.png",
                                                                           "sensitivity_2.png"]
    assert SENSITIVITY_COLUMNS * PANEL_IN[0] * DPI <= 2000 and (PAGE_ROWS * PANEL_IN[1] + 0.4) * DPI <= 2000


def test_the_report_has_a_row_per_grid_cell_and_the_summary_says_where_the_files_are(tmp_path):
    """Per grid cell: its values in their units, the tasks that ran, each figure's median (range) over
    the cell's ok tasks (a failed task left out), as numpy gives them; the terminal summary the same."""
    import numpy as np
    import pyarrow as pa

    from dsa_mj.sweep.report import cells, terminal_summary, write_report

    spec = parse_spec({**BASE, "seeds": [0, 1, 2], "grid": {"fine.k_N_per_m": [36.0, 46.0]}})
    tasks = spec.tasks()
    rms = {t.task_id: 1e-8 * (i + 1) for i, t in enumerate(tasks)}
    failed = tasks[-1].task_id  # seed 2, k 46: no figures
    rows = [{"task_id": t.task_id, "seed": t.seed, "fine.k_N_per_m": dict(t.values)["fine.k_N_per_m"],
             "status": "ok", "error": None, "wall_s": 1.0, "x_f_rms_m": rms[t.task_id],
             "x_f_pp_m": 4 * rms[t.task_id]} for t in tasks]
    rows[-1].update(status="failed", error="boom", x_f_rms_m=None, x_f_pp_m=None)
    table = pa.Table.from_pylist(rows)
    got = cells(table, spec)
    assert [c["label"] for c in got] == ["fine.k_N_per_m=36.0 N/m", "fine.k_N_per_m=46.0 N/m"]
    assert [(c["ok"], c["tasks"]) for c in got] == [(3, 3), (2, 3)]
    for c in got:
        k = c["values"]["fine.k_N_per_m"]
        mine = [rms[t.task_id] for t in tasks
                if dict(t.values)["fine.k_N_per_m"] == k and t.task_id != failed]
        assert c["figures"]["x_f_rms_m"]["median"] == pytest.approx(float(np.median(mine)))
        assert c["figures"]["x_f_rms_m"]["min"] == min(mine) and c["figures"]["x_f_rms_m"]["max"] == max(mine)
    assert got[0]["figures"]["x_f_rms_m"]["text"] == "30.0 nm (10.0-50.0 nm)"  # tasks 1, 3, 5 of k = 36
    md = write_report(tmp_path, spec, table)
    assert "| 1 | fine.k_N_per_m=36.0 N/m | 3/3 | " in md and "| 2 | fine.k_N_per_m=46.0 N/m | 2/3 | " in md
    text = terminal_summary(tmp_path, spec, json.loads((tmp_path / "report.json").read_text()))
    assert "6 tasks, 5 ok, 1 failed" in text
    cell = r"^1 +fine\.k_N_per_m=36\.0 N/m +3/3 +.*30\.0 nm \(10\.0-50\.0 nm\)"
    assert re.search(cell, text, flags=re.M), text
    assert f"files in {tmp_path}: report.md, report.json, figures/distributions.png" in text


def test_logscale_is_log_uniform_and_scale_uniform():
    """P(factor < 1) over [0.5, 2]: 1/2 log-uniform, 1/3 uniform; 400 seeds, within 4 sigma."""
    n = 400
    for law, p in (("logscale", 0.5), ("scale", 1 / 3)):
        spec = parse_spec({**BASE, "seeds": {"start": 0, "stop": n},
                           "random": {"floor.rms_m": {law: [0.5, 2.0]}}})
        below = sum(dict(t.values)["floor.rms_m"] < 1.0 for t in spec.tasks())
        assert abs(below - n * p) <= 4 * math.sqrt(n * p * (1 - p)), (law, below)


def test_store_unites_parts_and_table(tmp_path):
    sweep_store.write_row(tmp_path, {"task_id": "a", "status": "ok", "x.y": 1.5, "s": "completed"})
    sweep_store.write_row(tmp_path, {"task_id": "b", "status": "failed", "error": "ValueError: no"})
    (tmp_path / "parts" / ".c.parquet.1.tmp").write_bytes(b"half a file")  # a write cut short
    (tmp_path / "parts" / "d.parquet").write_bytes(b"PAR1 broken")
    t = sweep_store.read_table(tmp_path)
    assert t.column("task_id").to_pylist() == ["a", "b"]
    assert t.column("x.y").to_pylist() == [1.5, None]
    assert t.column("error").to_pylist() == [None, "ValueError: no"]
    table = sweep_store.consolidate(tmp_path)
    assert table.num_rows == 2 and (tmp_path / "results.parquet").exists()
    assert not list((tmp_path / "parts").glob("[ab].parquet"))
    sweep_store.write_row(tmp_path, {"task_id": "b", "status": "ok", "x.y": 2.0})  # a retried task wins
    assert sweep_store.read_table(tmp_path, ["b", "a", "zz"]).column("x.y").to_pylist() == [2.0, 1.5]
    flat = sweep_store.sim_columns({"tr1": {"w": [1.0, 2.0], "nan": math.nan}})
    assert flat == {"tr1.w.0": 1.0, "tr1.w.1": 2.0, "tr1.nan": None}


def test_a_task_the_sweeps_stop_ends_is_interrupted_neither_ok_nor_failed():
    """In a worker the stop is a request (dsa_mj.runtime.interrupts.request_stop: no signal reaches a dask
    task); the task's row says "interrupted" (the sweep does not store it: the rerun runs it)."""
    (task,) = parse_spec({**BASE, "seeds": [0]}, "s.toml").tasks()
    request_stop(signal.SIGTERM)
    try:
        row = execute_task(task)
    finally:
        request_stop(None)
    assert row["status"] == INTERRUPTED and row["error"] == "interrupted by SIGTERM"
    assert not any(k.startswith(("check.", "row.")) for k in row)
    assert execute_task(task)["status"] == "ok"  # the request withdrawn, the same task runs


def _wait_for(predicate, what: str, timeout_s: float = TIMEOUT_S) -> None:
    t_end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1 (ports chosen by the OS; the
    scheduler writes its address to a file); its address. Shut down after the module's tests."""
    from distributed import Client

    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    log = open(folder / "dask.log", "w")  # closed in finally
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                              env=ENV, cwd=folder, stdout=log, stderr=log)]
    try:
        _wait_for(lambda: scheduler_file.exists() and scheduler_file.stat().st_size > 0, "the scheduler")
        address = json.loads(scheduler_file.read_text())["address"]
        for _ in range(2):
            worker = [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host", "127.0.0.1",
                      "--nthreads", "1", "--no-nanny", "--no-dashboard", "--death-timeout", "30"]
            procs.append(subprocess.Popen(worker, env=ENV, cwd=folder, stdout=log, stderr=log))
        with Client(address, timeout=TIMEOUT_S) as c:
            c.wait_for_workers(2, timeout=TIMEOUT_S)
        yield address
    finally:  # the workers first (they say goodbye to the scheduler), then the scheduler
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        log.close()


def test_sweep_on_a_scheduler_and_two_worker_processes_matches_sequential_runs(scheduler, tmp_path, capsys):
    """A 2-task smoke sweep of fast_positioning with model mismatch on the separate processes:
    every figure equal to a sequential run's; the report's claims counted from the table."""
    spec = write(tmp_path / "s.toml", 'experiment = "fast_positioning"\nsmoke = true\nseeds = [0, 1]\n'
                 '[random]\n"fine.k_N_per_m" = { scale = [0.8, 1.2] }\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--scheduler", scheduler, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "2 workers (tcp://127.0.0.1:" in captured.err
    table = pq.read_table(out / "results.parquet")
    rows = {r["task_id"]: r for r in table.to_pylist()}
    task = load_spec(spec).tasks()[1]
    options = RunOptions(seed=task.seed, smoke=True, out=tmp_path / "seq", rerun="off", quiet=True)
    seq = run_experiment("fast_positioning", options, params=task.rig, design_params=task.design_rig)
    figures = sweep_store.sim_columns(seq["sim"])
    assert figures and all(rows[task.task_id][k] == v for k, v in figures.items())
    redesigned = run_experiment("fast_positioning", options, params=task.rig)  # designed from the rig
    assert sweep_store.sim_columns(redesigned["sim"]) != figures  # so the design's model is the nominal one
    report = json.loads((out / "report.json").read_text())
    # the static-precision claim is every check of its report row: +-2.5 nm and u_c flat, no hunting
    static = [c for c in table.column_names
              if c.startswith("check.") and ("static precision" in c or "u_c" in c)]
    assert len(static) == 6
    expected = sum(all(r[c] for c in static) for r in rows.values())
    assert report["claims"][0]["met"] == expected == claims(table, load_spec(spec))[0]["met"]
    assert set(report["sensitivity"]["tr1.max_abs_rel_m"]) == {"fine.k_N_per_m"}
    assert (out / "report.md").exists() and (out / "figures" / "sensitivity.png").exists()
    # figures readable: a grid of panels, no side beyond 2000 px, no strip
    import matplotlib.image

    for png in (out / "figures").glob("*.png"):
        h, w = matplotlib.image.imread(png).shape[:2]
        assert max(h, w) <= 2000 and max(h, w) / min(h, w) <= 4, (png.name, w, h)
    # the summary on stdout: the cell's figures in human units, the claims met, where the files are
    summary = captured.out
    assert "sweep s.toml: fast_positioning (smoke), 2 tasks, 2 ok, 0 failed" in summary
    cell = next(line for line in summary.splitlines() if line.startswith("1 "))
    assert "all tasks" in cell and re.search(r"\d nm \(\d", cell) and "/2 (" in cell
    assert report["cells"][0]["label"] == "all tasks" and report["cells"][0]["ok"] == 2
    for c in report["claims"]:
        assert f"  {c['claim']}: {c['met']}/{c['of']} (" in summary
    assert f"files in {out}: report.md, report.json, results.parquet, figures/" in summary
    md = (out / "report.md").read_text()
    assert "## Per grid cell" in md and "| 1 | all tasks | 2/2 |" in md


def test_claims_select_the_checks_by_their_row_ids_and_refuse_a_claim_that_selects_nothing():
    spec = parse_spec({"experiment": "fast_positioning", "smoke": True, "seeds": [0, 1, 2]}, "s.toml")
    ok = {"status": "ok", "tr1.positioning_30nm_s": 0.41, "row.static_precision": True,
          "row.tr12_relative": True, "row.speed_limit": True}
    table = sweep_store.table_of([
        ok,
        {**ok, "row.speed_limit": False, "tr1.positioning_30nm_s": 0.43},
        {"status": "failed"},  # a failed task meets no claim
    ])
    got = {c["claim"]: c["met"] for c in claims(table, spec)}
    assert list(got.values()) == [2, 1, 2, 1, 1] and all(c["of"] == 3 for c in claims(table, spec))
    assert "no lock loss" in list(got)[3]
    nothing = r"claim .speed < 0.40 m/s.* selects no check column \['row.speed_limit'\]"
    with pytest.raises(ValueError, match=nothing):
        claims(table.drop_columns(["row.speed_limit"]), spec)
    only_failed = sweep_store.table_of([{"status": "failed"}, {"status": "failed"}])
    assert [c["met"] for c in claims(only_failed, spec)] == [0] * 5


def test_a_tasks_row_carries_its_report_rows_and_the_speed_claim_follows_a_lock_loss(tmp_path):
    """result.json's checks carry their row ids; the task's row has one ``row.<id>`` column per report
    row (all of its checks pass). With a lock limit of 0.1 m/s Tr1 stops on lock loss: the task is
    "stopped" (its checks not evaluated, no ``row.`` column) and meets no claim."""
    spec = parse_spec({"experiment": "fast_positioning", "smoke": True, "seeds": [0],
                       "grid": {"sensor.v_max_m_per_s": [0.1]}}, "s.toml")
    (task,) = spec.tasks()
    row = execute_task(task, keep_dir=str(tmp_path))
    assert row["status"] == STOPPED and "control interferometer lost lock at tick" in row["error"]
    result = json.loads(next(tmp_path.glob("*/fast_positioning.stopped/result.json")).read_text())
    assert result["status"] == "stopped" and result["runs"]["tr1"] == "interferometer lost lock"
    assert {c["row"] for c in result["checks"]} == set(SUITE["fast_positioning"].row_ids)
    assert all(c["pass"] is None for c in result["checks"])
    assert not any(k.startswith(("row.", "check.")) for k in row)
    claimed = claims(sweep_store.table_of([row]), spec)
    assert claimed and all(c["met"] == 0 for c in claimed)
    (ok_task,) = parse_spec({"experiment": "fast_positioning", "smoke": True, "seeds": [0]}, "s.toml").tasks()
    ok = execute_task(ok_task, keep_dir=str(tmp_path / "ok"))
    assert ok["status"] == "ok", ok["error"]
    ok_result = json.loads(next((tmp_path / "ok").glob("*/fast_positioning/result.json")).read_text())
    by_row: dict = {}
    for c in ok_result["checks"]:
        by_row.setdefault(c["row"], []).append(c["pass"])
    assert set(by_row) - {None} == set(SUITE["fast_positioning"].row_ids)
    assert {f"row.{r}": all(v) for r, v in by_row.items() if r is not None} == {
        k: v for k, v in ok.items() if k.startswith("row.")}


def test_sweep_records_failures_and_resumes(scheduler, tmp_path, capsys):
    # K_af = 1 V/N is in range and consistent with the rest, but no fine loop can be designed
    # from it: the spec loads (dsa_mj/sweep/spec.py says why) and the task fails, its error the
    # one line naming the parameter (friction statistics no Beta law has, as used here before,
    # are refused when the spec is loaded since the config cross-checks)
    spec = write(tmp_path / "s.toml", 'experiment = "sliding_mode"\nsmoke = true\nseeds = [0, 1]\n'
                 'design = "rig"\n[grid]\n"fine.K_af_N_per_V" = [0.0259, 1.0]\n')  # designed from each rig
    out = tmp_path / "out"
    assert run_sweep(spec, out=out, scheduler=scheduler, report=False) == 1  # a task failed
    err = capsys.readouterr().err
    assert "4 tasks: 0 done earlier, 4 run now" in err and "2 ok, 2 failed" in err
    assert "[sweep] 4/4 " in err and ", ETA 0 s" in err  # a line per task on a pipe
    assert "failed (" in err and "cannot be designed from fine.K_af_N_per_V = 1 N/V" in err  # ... saying why
    t = pq.read_table(out / "results.parquet")
    rows = {(r["seed"], r["fine.K_af_N_per_V"]): r for r in t.to_pylist()}
    assert {k: r["status"] for k, r in rows.items()} == {(0, 0.0259): "ok", (1, 0.0259): "ok",
                                                           (0, 1.0): "failed", (1, 1.0): "failed"}
    assert rows[(0, 1.0)]["error"].startswith("DesignError: the controllers cannot be designed from "
                                               "fine.K_af_N_per_V = 1 N/V (nominal 0.0259 N/V): ")
    assert rows[(0, 0.0259)]["k_sw_bound_V"] > 0 and rows[(0, 0.0259)]["wall_s"] > 0
    assert isinstance(rows[(0, 0.0259)]["check.sliding poles (21): largest real part"], bool)
    # one more seed, and its runs recorded (recording does not change a task's id)
    more = write(tmp_path / "s.toml", "record = true\n" + spec.read_text().replace("[0, 1]", "[0, 1, 2]"))
    assert run_sweep(more, out=out, scheduler=scheduler, report=False) == 1
    assert "6 tasks: 4 done earlier, 2 run now" in capsys.readouterr().err
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 6
    assert len({r["worker"] for r in table.to_pylist()}) <= 2  # the worker processes serve many tasks
    new = [r["task_id"] for r in table.to_pylist() if r["seed"] == 2 and r["status"] == "ok"]
    assert [p.parent.parent.name for p in (out / "runs").glob("*/sliding_mode/recording.rrd")] == new
    assert run_sweep(more, out=out, scheduler=scheduler, report=False) == 1  # nothing to run: no cluster
    assert "6 tasks: 6 done earlier, 0 run now" in capsys.readouterr().err


def _stops(err: str, signame: str) -> tuple[int, int, set[str]]:
    """(tasks handed to the workers, not) when the sweep stopped, and the labels of those it stopped."""
    stop = re.search(rf"interrupted by {signame}: stopping (\d+) task\(s\) handed to the workers, (\d+) not "
                     "started", err)
    assert stop, err[-3000:]
    label = r"(?:cell \d+/\d+: .*?, )?seed \d+(?: \([^)]*\))?"  # dsa_mj.sweep.spec.Task.label
    stopped = set(re.findall(rf"\d+/\d+ ({label}): stopped, not stored", err))
    return int(stop[1]), int(stop[2]), stopped


def _check_stopped_sweep(spec: Path, out: Path, err: str, signame: str) -> int:
    """Every stored row ran to its end ("ok"), none of the stopped tasks is stored and no task was
    handed out after the signal; the rerun's plan holds the others. Returns how many are stored."""
    tasks, todo = plan(load_spec(spec), out)
    stored = sweep_store.read_rows(out)
    handed, not_started, stopped = _stops(err, signame)
    assert stored and all(r["status"] == "ok" for r in stored.values())
    assert 1 <= len(stopped) <= handed
    assert stopped <= {t.label() for t in todo}
    assert not stopped & {t.label() for t in tasks if t.task_id in stored}
    assert len(stored) + len(stopped) + not_started == len(tasks)  # finished, stopped, never started
    assert len(todo) == len(tasks) - len(stored)
    return len(stored)


def test_sigterm_stops_a_sweep_on_a_scheduler_and_leaves_its_workers_serving(scheduler, tmp_path, capsys):
    """`dsa-mj sweep` in this process, SIGTERM once a task is stored: no further task is handed out,
    the tasks on the two remote workers are asked to stop and are not stored (not as failed either),
    exit 143; the request is withdrawn from the workers (they serve the next sweeps of this
    module). Full fast_positioning runs (0.6 s and more each: still running when the signal comes)."""
    spec = write(tmp_path / "s.toml", 'experiment = "fast_positioning"\nseeds = { start = 0, stop = 4 }\n')
    out = tmp_path / "out"
    main_thread = threading.main_thread().ident

    def signal_once_a_task_is_stored() -> None:
        _wait_for(lambda: any((out / "parts").glob("*.parquet")), "a stored task")
        signal.pthread_kill(main_thread, signal.SIGTERM)

    threading.Thread(target=signal_once_a_task_is_stored, daemon=True).start()
    assert main(["sweep", str(spec), "--scheduler", scheduler, "--out", str(out)]) == 143
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-2:] == [
        f"sweep: interrupted by SIGTERM: {len(sweep_store.read_rows(out))} of 4 tasks ran and are stored in "
        f"{out}; rerun the same command to run the other {4 - len(sweep_store.read_rows(out))}",
        "dsa-mj: interrupted by SIGTERM"]
    _check_stopped_sweep(spec, out, err, "SIGTERM")
    from distributed import Client

    with Client(scheduler, timeout=TIMEOUT_S) as client:  # withdrawn: they run the next tasks to the end
        assert client.run(requested_signal) and set(client.run(requested_signal).values()) == {None}


def test_a_grid_value_the_rig_cannot_have_is_refused_when_the_spec_is_loaded(tmp_path):
    spec = write(tmp_path / "s.toml", 'experiment = "floor_disturbance"\nsmoke = true\n'
                 '[grid]\n"friction.std_N" = [6.1, 500.0]\n')  # 500 N: no Beta law on [7.7, 40.2] N
    with pytest.raises(ConfigError, match="std_N = 500") as e:
        load_spec(spec)
    assert "\n" not in str(e.value)


def _sweep_process(tmp_path: Path, workers: int, experiment: str = "floor_disturbance",
                   smoke: bool = True) -> tuple[subprocess.Popen, Path, Path]:
    """`dsa-mj sweep` of 12 tasks on a local cluster, in a session of its own (a terminal's process
    group: the workers are in it too)."""
    spec = write(tmp_path / "s.toml", f'experiment = "{experiment}"\nsmoke = {str(smoke).lower()}\n'
                 "seeds = { start = 0, stop = 12 }\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "sweep", str(spec), "--out", str(out),
                             "--workers", str(workers)], env=ENV, cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    return proc, spec, out


def _start_sweep(tmp_path: Path, workers: int, **what) -> tuple[subprocess.Popen, Path, Path]:
    """:func:`_sweep_process`, returned once the first task is stored."""
    proc, spec, out = _sweep_process(tmp_path, workers, **what)
    _wait_for(lambda: any((out / "parts").glob("*.parquet")) or proc.poll() is not None, "a finished task")
    return proc, spec, out


def test_ctrl_c_stops_a_local_sweep_cleanly(tmp_path):
    """SIGINT to the whole process group (a Ctrl-C) once a task is stored: exit 130, no worker
    tracebacks (the workers block SIGINT: the sweep asks their runs to stop), the finished tasks
    kept, those handed to the workers stopped and not stored. Full fast_positioning runs (0.6 s and
    more)."""
    proc, spec, out = _start_sweep(tmp_path, workers=2, experiment="fast_positioning", smoke=False)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-2:]
    assert last[0].startswith("sweep: interrupted by SIGINT: ") and last[1] == "dsa-mj: interrupted by SIGINT"
    assert "2 workers (local processes)" in err
    _check_stopped_sweep(spec, out, err, "SIGINT")


def _spawned(pid: int) -> list[int]:
    """The processes ``pid`` has spawned with multiprocessing (dask's worker processes)."""
    found = []
    for child in psutil.Process(pid).children():
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                found.append(child.pid)
        except psutil.Error:  # gone meanwhile
            pass
    return found


def _blocked_signals(pid: int) -> set[int]:
    """The signals process ``pid`` blocks (Linux: /proc/PID/status, SigBlk)."""
    line = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("SigBlk:"))
    mask = int(line.split()[1], 16)
    return {n for n in range(1, 65) if mask >> (n - 1) & 1}


@pytest.mark.parametrize("when", ["after its first line", "once its workers are spawned"])
def test_ctrl_c_while_the_local_cluster_starts_ends_the_sweep(tmp_path, when):
    """A Ctrl-C in the first seconds, while the local cluster starts: exit 130 at once (the cluster
    shut down as soon as it is up), nothing stored, no worker traceback. Before, SIGINT was ignored
    in the whole process while the cluster started (for the workers to inherit SIG_IGN): the sweep
    ran on as if nothing had happened."""
    proc, spec, out = _sweep_process(tmp_path, workers=2)
    first = proc.stderr.readline()
    assert first.startswith("sweep: 12 tasks: 0 done earlier, 12 run now"), first
    if when == "once its workers are spawned":  # worker processes that would take the Ctrl-C
        _wait_for(lambda: len(_spawned(proc.pid)) >= 2 or proc.poll() is not None, "the worker processes")
        if Path("/proc/self/status").exists():  # they block both signals (a group's SIGTERM too)
            assert all({signal.SIGINT, signal.SIGTERM} <= _blocked_signals(w) for w in _spawned(proc.pid))
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-2:] == [
        f"sweep: interrupted by SIGINT: 0 of 12 tasks ran and are stored in {out}; rerun the same command "
        "to run the other 12", "dsa-mj: interrupted by SIGINT"]
    assert not list(out.glob("parts/*.parquet")) and len(plan(load_spec(spec), out)[1]) == 12
    print(f"exit {time.monotonic() - t0:.2f} s after the Ctrl-C ({when})")


def test_sigkill_loses_only_the_tasks_in_flight(tmp_path):
    proc, spec, out = _start_sweep(tmp_path, workers=1)
    children = psutil.Process(proc.pid).children(recursive=True)
    stored = {p.stem for p in (out / "parts").glob("*.parquet")}
    proc.kill()
    proc.communicate(timeout=TIMEOUT_S)
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive  # the worker processes do not outlive the sweep
    tasks, todo = plan(load_spec(spec), out)
    assert stored and stored <= {t.task_id for t in tasks} - {t.task_id for t in todo}
