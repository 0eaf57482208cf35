"""fastest_move: seeds, the verdict on candidates, the Pareto front, and the smoke run end to end
(result contract, the move file reproducing the recorded r(t), the move on fast_positioning, also
through the lab-rig driver against the emulator)."""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from dsa_mj.loop import StopReason
from dsa_mj.params import ConfigError, RigParams
from dsa_mj.record import read_recording
from dsa_mj.trajectory.optimal import JerkLimits, load_move, save_move, time_optimal
from experiments import fastest_move as fm
from experiments.common import RunOptions
from experiments.fastest_move import search as fs
from experiments.run import run_experiment

RIG = RigParams.default()
BENCH = fs.Bench.of(RIG)
MARGINS = fs.Margins.from_rig(RIG)
COUNT = RIG.sensor.resolution_m
SOFT = JerkLimits(v_max_m_per_s=0.3, a_max_m_per_s2=10.0, j_max_m_per_s3=300.0)
SOFT_MOVE = time_optimal(0.0, 0.1, SOFT)


def test_evaluation_seeds_never_meet_the_tuning_seeds():
    assert fs.evaluation_seeds(0) == (0, 1, 2, 3, 4)
    for seed in range(min(fs.TUNING_SEEDS) - fs.N_EVALUATION_SEEDS + 1, max(fs.TUNING_SEEDS) + 1):
        with pytest.raises(ValueError, match="tuning seed"):
            fs.evaluation_seeds(seed)
    for seed in (min(fs.TUNING_SEEDS) - fs.N_EVALUATION_SEEDS, max(fs.TUNING_SEEDS) + 1):
        assert not set(fs.evaluation_seeds(seed)) & set(fs.TUNING_SEEDS)


def test_the_experiment_refuses_overlapping_seeds(tmp_path):
    with pytest.raises(SystemExit, match="include the tuning seed"):
        run_experiment(
            "fastest_move", RunOptions(seed=999, smoke=True, out=tmp_path, rerun="off", quiet=True)
        )


def test_margins_are_inside_the_rigs_limits():
    assert MARGINS.speed_m_per_s < RIG.sensor.v_max_m_per_s
    assert MARGINS.force_N < RIG.coarse.F_max_N
    assert MARGINS.rel_m < RIG.fine.stroke_m


def _run(**kw) -> dict:
    base = {
        "positioning_10nm_s": 0.33,
        "positioning_30nm_s": 0.32,
        "settling_10nm_s": 0.0,
        "settling_30nm_s": 0.0,
        "static_pp_m": 4 * COUNT,
        "max_speed_m_per_s": 0.3,
        "max_force_N": 100.0,
        "max_abs_rel_m": 1e-4,
        "stop": StopReason.COMPLETED.value,
    }
    return {**base, **kw}


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({"max_speed_m_per_s": 0.381}, "speed"),
        ({"max_force_N": 226.0}, "force"),
        ({"max_abs_rel_m": 0.6e-3}, "stroke"),
        ({"static_pp_m": 5 * COUNT}, "static"),
        ({"positioning_10nm_s": math.nan}, "not settled"),
        ({"max_force_N": 250.0, "max_speed_m_per_s": 0.39}, "force + speed"),
        (
            {"stop": StopReason.END_STOP.value, "max_force_N": 300.0},
            "run stopped: fine actuator at its end stop",
        ),
        # the lock trips on a tick the record does not hold: a recorded peak inside the margin
        ({"stop": StopReason.LOCK_LOSS.value, "max_speed_m_per_s": 0.3}, "speed (run stopped: "),
    ],
)
def test_judge_names_the_binding_limit(change, why):
    assert fs.judge(_run(), MARGINS)[0] == ""
    assert fs.judge(_run(**change), MARGINS)[0].startswith(why)


def test_the_kinematic_verdict_leaves_settling_and_static_precision_to_the_learning():
    for change in ({"static_pp_m": 5 * COUNT}, {"positioning_10nm_s": math.nan}):
        assert fs.judge(_run(**change), MARGINS, settle=False)[0] == ""
    stopped = {"stop": StopReason.END_STOP.value}
    for change, why in (({"max_force_N": 226.0}, "force"), (stopped, "run stopped")):
        assert fs.judge(_run(**change), MARGINS, settle=False)[0].startswith(why)


#: a 289.7 ms move whose SMC asks 228-237 N without a table on the tuning seeds: over the 225 N margin,
#: under the 250 N cap
OVER_THE_MARGIN = JerkLimits(v_max_m_per_s=0.3776, a_max_m_per_s2=15.0, a_brake_max_m_per_s2=17.0,
                             j_max_m_per_s3=13082.0)
#: docs/design.md §9's fact: 24 m/s^2 on 8.5 kg saturates the 250 N motor
SATURATING = JerkLimits(v_max_m_per_s=0.37, a_max_m_per_s2=24.0, j_max_m_per_s3=2000.0)


def test_a_move_is_learned_over_the_force_margin_but_never_at_the_motors_cap():
    admission = MARGINS.before_learning(RIG)
    assert MARGINS.force_N < admission.force_N < RIG.coarse.F_max_N
    assert fs.judge(_run(max_force_N=240.0), admission, settle=False)[0] == ""
    assert fs.judge(_run(max_force_N=RIG.coarse.F_max_N), admission, settle=False)[0] == "force"
    # the table's runs are judged on the margins themselves
    assert fs.judge(_run(max_force_N=240.0), MARGINS, settle=False)[0] == "force"
    for limits, kept in ((OVER_THE_MARGIN, True), (SATURATING, False)):
        c = fs.evaluate_candidate(BENCH, limits, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, admission, settle=False)
        assert c.feasible is kept, c.rejected
        assert c.ratios["force"] * admission.force_N > MARGINS.force_N  # over the margin on a seed
    over = fs.evaluate_candidate(BENCH, OVER_THE_MARGIN, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS,
                                 settle=False)
    assert over.rejected.startswith("force")


def test_the_moves_learned_include_the_shortest_that_kept_the_force_margin_without_a_table():
    from experiments.fastest_move import learned as fl

    kept = [_cand(0.2881, 247.0), _cand(0.2885, 240.0), _cand(0.2890, 235.0), _cand(0.2895, 230.0),
            _cand(0.2921, 211.0), _cand(0.2926, 212.0)]
    for i, c in enumerate(kept):  # distinct moves
        c.limits = replace(SOFT, a_max_m_per_s2=SOFT.a_max_m_per_s2 + i)
    short = fs.SearchResult(candidates=[_cand(0.287, 250.0, "rejected"), *kept], best=kept[0], message="",
                            bounds=[])
    found = fs.SearchResult(candidates=[], best=None, message="", bounds=[])
    plan = replace(fl.Plan.of((20,), smoke=False), candidates=0)
    moves = fl.learnable(found, short, plan, MARGINS.force_N)
    assert [c.move_s for _, c in moves] == [0.2881, 0.2885, 0.2890, 0.2921]
    assert moves[-1][0] == "shortest moves, force margin kept"


def test_static_precision_is_judged_in_interferometer_counts():
    # 4 counts of 1.25 nm is 5 nm whichever way r - x_f rounds; 5 counts is not
    assert MARGINS.static_ok(4 * COUNT * (1 + 1e-9)) and MARGINS.static_ok(4 * COUNT * (1 - 1e-9))
    assert not MARGINS.static_ok(5 * COUNT) and not MARGINS.static_ok(math.nan)


def test_infeasible_candidates_are_rejected_with_their_reason_and_no_objective():
    c = fs.evaluate_candidate(BENCH, SATURATING, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS)
    assert c.status == "rejected" and c.rejected == f"force (seed {fs.TUNING_SEEDS[0]})"
    assert c.seeds == [fs.TUNING_SEEDS[0]]  # the other seeds are not run
    assert c.ratios["force"] > 1.0 and c.objective_s == math.inf
    # harder still: the lens hits its end stop, and the run's stop is the reason
    harder = JerkLimits(v_max_m_per_s=0.38, a_max_m_per_s2=29.0, j_max_m_per_s3=50000.0)
    c = fs.evaluate_candidate(BENCH, harder, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS)
    assert c.rejected == f"run stopped: {StopReason.END_STOP.value} (seed {fs.TUNING_SEEDS[0]})"
    slow_margin = replace(MARGINS, speed_m_per_s=0.25)
    c = fs.evaluate_candidate(BENCH, SOFT, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, slow_margin)
    assert c.rejected.startswith("speed") and c.objective_s == math.inf


def test_a_feasible_candidate_keeps_every_margin_on_every_seed():
    c = fs.evaluate_candidate(BENCH, SOFT, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS)
    assert c.status == "feasible" and c.seeds == list(fs.TUNING_SEEDS)
    assert all(r["stop"] == StopReason.COMPLETED.value for r in c.runs)
    assert c.worst("max_speed_m_per_s") <= MARGINS.speed_m_per_s and c.worst("max_force_N") <= MARGINS.force_N
    traj = time_optimal(0.0, 0.1, SOFT)
    # soft enough to arrive within +-10 nm: positioning = the move
    assert c.worst("positioning_10nm_s") == pytest.approx(traj.duration_s, abs=1e-12)
    # pruned once one seed alone cannot beat the best so far; finishing it gives the complete figures
    p = fs.evaluate_candidate(BENCH, SOFT, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS, beat_s=0.1)
    assert p.status == "pruned" and p.seeds == [fs.TUNING_SEEDS[0]]
    fs.evaluate_candidate(BENCH, SOFT, fs.TUNING_SEEDS, fs.SMOKE_HORIZON, MARGINS, resume=p)
    assert p.status == "feasible" and p.runs == c.runs


def _cand(p10: float, force: float, status: str = "feasible") -> fs.Candidate:
    c = fs.Candidate(
        limits=SOFT,
        move_s=p10,
        seeds=[1],
        runs=[_run(positioning_10nm_s=p10, positioning_30nm_s=p10, max_force_N=force)],
    )
    c.rejected = "force (seed 1)" if status == "rejected" else ""
    c.pruned = "behind" if status == "pruned" else ""
    return c


def test_pareto_front_keeps_the_non_dominated_feasible_candidates():
    a, b, c, d, e = (
        _cand(0.40, 50),
        _cand(0.35, 80),
        _cand(0.36, 90),
        _cand(0.33, 120),
        _cand(0.30, 200, "rejected"),
    )
    front = fs.pareto_front([c, e, a, d, b], lambda x: x.worst("max_force_N"))
    assert front == [a, b, d]  # c is beaten by b on both counts; e broke a limit


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("fastest")
    out = run_experiment(
        "fastest_move", RunOptions(seed=0, smoke=True, out=out_dir, rerun="save", quiet=True)
    )
    return out, out_dir / "fastest_move"


def test_smoke_run_writes_the_contract(smoke):
    out, folder = smoke
    assert json.loads((folder / "result.json").read_text()) == out
    sim = out["sim"]
    assert sim["evaluation_seeds"] == [0, 1, 2, 3, 4] and sim["tuning_seeds"] == list(fs.TUNING_SEEDS)
    for name in ("best", "tr1", "tr2"):
        s = sim[name]
        assert set(fs.RUN_FIGURES) | {"stop", "per_seed"} <= set(s)
        assert s["per_seed"]["seed"] == sim["evaluation_seeds"]
        assert all(len(s["per_seed"][k]) == 5 for k in fs.RUN_FIGURES)
        assert s["max_speed_m_per_s"] == pytest.approx(float(np.median(s["per_seed"]["max_speed_m_per_s"])))
    assert set(sim["best"]["limits"]) == {
        "v_max_m_per_s",
        "a_max_m_per_s2",
        "a_brake_max_m_per_s2",
        "j_max_m_per_s3",
    }
    record = sim["search"]["record"]
    assert len(record) == sim["search"]["candidates"] >= 4
    assert sim["best_tuning"]["status"] == "feasible"  # the chosen candidate ran every tuning seed in margin
    assert all(r["rejected"] for r in record if r["status"] == "rejected")
    assert sim["pareto"]["force"] and sim["pareto"]["jerk"]
    assert {"fig14_fastest_vs_tr1_tr2.png", "pareto.png"} <= {
        p.name for p in (folder / "figures").glob("*.png")
    }
    names = [c["name"] for c in out["checks"]]
    assert any("every evaluation seed" in n for n in names) and any("static" in n for n in names)


def test_the_run_ends_with_the_best_limits_its_times_and_the_move_file(smoke):
    """The closing lines: the limits in their units, the times and the static error in ms and nm, the
    targets met, where best_move.toml is; the check table calls the study's targets "target", with
    human units (no exponents)."""
    from experiments.run import format_checks

    out, folder = smoke
    text = "\n".join(fm.terminal_summary(out, folder))
    lim = out["sim"]["best"]["limits"]
    assert f"v {lim['v_max_m_per_s']:.3f} m/s, a " in text and " m/s^2 speeding up / " in text
    assert f"j {lim['j_max_m_per_s3']:.0f} m/s^3" in text or f"j {lim['j_max_m_per_s3']:.1f} m/s^3" in text
    time = r"(\d[\d.]* ms( \(.*?\))?|not within the record)"  # a smoke run's moves do not arrive
    assert re.search(rf"into \+-10 nm {time}, into \+-30 nm {time} from the move's start", text), text
    assert re.search(rf"settles into \+-10 nm {time} after", text)
    assert re.search(r"static error r - x_f \d[\d.]* nm", text), text
    targets = [c for c in out["checks"] if c["name"].startswith("best:")]
    assert f"targets: {sum(c['pass'] for c in targets)} of {len(targets)} met" in text
    assert f"move file: {folder / fm.MOVE_FILE} (run it: dsa-mj run fast_positioning --trajectory" in text
    table = format_checks("fastest_move", out["checks"], reference="target")
    assert table.splitlines()[1].split()[:2] == ["check", "target"]
    assert not re.search(r"\de[-+]?\d", table + text), table
    assert "300 ms" in table  # the +-10 nm median target


def test_the_move_file_reproduces_the_recorded_reference(smoke):
    out, folder = smoke
    rec = read_recording(folder / "recording.rrd")
    assert {"best/r", "tr1/r", "tr2/r"} <= set(rec)
    traj = load_move(folder / fm.MOVE_FILE, t0_s=out["sim"]["t0_s"])
    assert traj.limits.to_dict() == out["sim"]["best"]["limits"]
    r, _, _ = traj.evaluate(rec["best/tick"] / RIG.fs_hz)
    # exact but for the recording's display scale (r is stored in mm and read back in m: one
    # multiplication and one division by 1e3, each rounded to half an ulp; tests/test_record.py)
    np.testing.assert_allclose(r, rec["best/r"], rtol=1e-15, atol=0)


def test_fast_positioning_runs_the_move_file(smoke, tmp_path):
    _, folder = smoke
    out = run_experiment(
        "fast_positioning",
        RunOptions(
            seed=0, smoke=True, out=tmp_path, rerun="off", quiet=True, trajectory=folder / fm.MOVE_FILE
        ),
    )
    s = out["sim"]["move"]
    assert s["stop"] == StopReason.COMPLETED.value and 0 < s["max_speed_m_per_s"] < MARGINS.speed_m_per_s
    assert any(c["name"].startswith("move file") for c in out["checks"])
    bad = tmp_path / "bad.toml"
    bad.write_text("format = 'nope'\n")
    with pytest.raises(ConfigError, match=r"--trajectory: .*not a move file"):
        run_experiment(
            "fast_positioning", RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True, trajectory=bad)
        )


@pytest.mark.parametrize(
    ("move", "key"),
    [
        (time_optimal(0.0, 0.1, replace(SOFT, v_max_m_per_s=RIG.sensor.v_max_m_per_s)),
         "limits.v_max_m_per_s"),
        (time_optimal(0.0, 0.1, replace(SOFT, a_max_m_per_s2=RIG.coarse.F_max_N / RIG.coarse.m_c_kg,
                                        j_max_m_per_s3=1e5)), "limits.a_max_m_per_s2"),
        (time_optimal(0.0, RIG.friction.rail_max_m + 0.01, SOFT), "move.target_m"),
        (None, "wrong type"),
    ],
)
def test_fast_positioning_refuses_a_move_beyond_the_rig_before_any_run(tmp_path, capsys, move, key):
    from dsa_mj.cli import main as cli

    path = tmp_path / "move.toml"
    if move is None:  # a table that is not a table
        path.write_text(save_move(path, SOFT_MOVE).read_text().replace("[move]\n", "move = 5\n[unused]\n"))
    else:
        save_move(path, move)
    argv = ["run", "fast_positioning", "--smoke", "--quiet", "--rerun", "save",
            "--out", str(tmp_path / "out"), "--trajectory", str(path)]
    assert cli.main(argv) == 2  # a user error: one line, no traceback
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("dsa-mj: fast_positioning: --trajectory: ") and str(path) in line and key in line
    assert not (tmp_path / "out" / "fast_positioning" / "recording.rrd").exists()  # nothing ran


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_move_file_runs_through_the_lab_rig_driver(smoke, tmp_path, rig_key_file):
    _, folder = smoke
    port = _free_udp_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dsa_mj.cli",
            "rig",
            "emulate",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--mode",
            "lockstep",
            "--seed",
            "0",
            "--key",
            str(rig_key_file),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline, line = time.monotonic() + 120.0, ""
        while "listening" not in line:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            line = proc.stdout.readline()
        out = run_experiment(
            "fast_positioning",
            RunOptions(
                seed=0,
                smoke=True,
                out=tmp_path,
                rerun="save",
                quiet=True,
                rig=f"127.0.0.1:{port}",
                arm=True,
                rig_timeout_s=5.0,
                rig_key=rig_key_file,
                trajectory=folder / fm.MOVE_FILE,
            ),
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    rec = read_recording(tmp_path / "fast_positioning" / "recording.rrd")
    assert np.all(rec["move/supervisor_ok"] == 1.0) and np.ptp(rec["move/x_c"]) > 1e-4  # armed: it moved
    assert np.max(np.abs(rec["move/e"])) < 1e-6
    assert out["sim"]["move"]["stop"] == StopReason.COMPLETED.value


def test_a_shaping_variant_keeps_the_benchs_own_design_constants():
    from dsa_mj.design.params import DesignParams

    ((label, change),) = list(fm.SHAPING_VARIANTS.items())[:1]
    own = replace(BENCH, design=replace(DesignParams(), pid_gain=0.5 * DesignParams().pid_gain))
    shaped = own.with_design_changes(**change)
    assert shaped.design == replace(own.design, **change) and shaped.design.pid_gain == own.design.pid_gain
    assert shaped.params == own.params and shaped.design_params == own.design_params
    assert BENCH.with_design_changes(**change).design == replace(DesignParams(), **change), label


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """``fastest_move --learn --smoke``: the search's shortest learnable move and its best, learned on two
    rigs (evaluation seeds 0, 1) over three tuning trials, judged on a fresh trial (1.5 s records)."""
    out_dir = tmp_path_factory.mktemp("fastest_learn")
    out = run_experiment("fastest_move", RunOptions(seed=0, smoke=True, out=out_dir, rerun="off", quiet=True,
                                                    learn=True, figures=False))
    return out, out_dir / "fastest_move"


def test_learning_the_fastest_move_settles_no_later_on_fresh_trials(learned):
    from experiments.fastest_move import learned as fl

    out, folder = learned
    sim = out["sim"]
    lr = sim["learn"]
    plan = lr["plan"]
    assert plan["seeds"] == [0, 1] and plan["judging_trials"] == list(fl.SMOKE_JUDGING_TRIALS)
    assert lr["best"] is not None and sim["best"]["learned"]
    assert sim["best_unlearned"]["per_seed"]["seed"] == [0, 1, 2, 3, 4]  # the search's best, unlearned
    entry = lr["candidates"][lr["best"]]
    assert [r["seed"] for r in entry["rigs"]] == [0, 1]
    for rig in entry["rigs"]:
        assert [t["trial"] for t in rig["tuning"]] == list(range(fl.SMOKE_TUNING_TRIALS))
        assert rig["tuning"][0]["u_c_ff_peak_V"] == 0.0  # trial 0 runs without a table
        fresh = rig["judging"]
        assert [t["trial"] for t in fresh] == list(fl.SMOKE_JUDGING_TRIALS)
        # the learned table on a fresh trial of the rig: settles into +-10 nm no later than without it
        assert all(t["settling_10nm_s"] <= rig["tuning"][0]["settling_10nm_s"] for t in fresh), rig
        assert all(not t["violates"] for t in fresh), fresh
    # sim.best: the judging trials of the learned best, one entry per rig and trial
    assert sim["best"]["per_seed"]["seed"] == [0] * len(fl.SMOKE_JUDGING_TRIALS) + [1] * len(
        fl.SMOKE_JUDGING_TRIALS)
    assert sim["best"]["per_seed"]["positioning_10nm_s"] == [t["positioning_10nm_s"] for r in entry["rigs"]
                                                              for t in r["judging"]]
    # the moves learned: the kinematic search's shortest, the search's shortest learnable, its best
    assert sim["shortest_moves"]["kept"] >= 1
    sources = [e["from"] for e in lr["candidates"]]
    assert "search's best" in sources and "shortest moves" in sources
    assert [e["move_s"] for e in lr["candidates"]] == sorted(e["move_s"] for e in lr["candidates"])
    check = next(c for c in out["checks"] if c["name"].startswith("learned best:"))
    assert check["pass"] is True
    # the move file holds the learned best's move; each rig's table applies to it in fast_positioning
    assert load_move(folder / fm.MOVE_FILE, t0_s=plan["t0_s"]).duration_s == pytest.approx(entry["move_s"])
    assert lr["feedforward_files"] == [fl.FEEDFORWARD_FILE.format(seed=s) for s in (0, 1)]
    assert all((folder / f).is_file() for f in lr["feedforward_files"])


def test_learn_is_refused_where_it_means_nothing(tmp_path):
    with pytest.raises(SystemExit, match="fine_loop takes no --learn; these do: fastest_move"):
        run_experiment("fine_loop", RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True, learn=True))
