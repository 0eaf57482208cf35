"""``dsa-mj calibrate`` and the identification experiments against a lab rig they do not know: the
rig emulator (``dsa-mj rig emulate --config HIDDEN``, a separate process, lock-step) serves a rig
10-20 % off the defaults in k, c, K_af, K_ac, the frame, the floor and the friction; the host
assumes the defaults and reads only the rig interface. The truth is read here, to check.

Targets: k, K_af, K_ac within 5 %, c within 15 %, the frame mode within 3 %, friction mean
within 10 %, floor rms within 25 %; the twin's Tr1/Tr2 max error in motion and max x_f - x_c within
25 % of the rig's. The full plan's time through the emulator: benchmarks/bench_calibrate.py.
"""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from record_checks import assert_series_views_name_their_units

from dsa_mj.cli import main as cli
from dsa_mj.design import make_design
from dsa_mj.identification.friction import FrictionResult
from dsa_mj.identification.sequence import Identification
from dsa_mj.params import RigParams
from dsa_mj.record import read_blueprint_views, read_recording
from dsa_mj.sim.plant import Plant
from dsa_mj.twin.calibrate import calibrate, effective_samples
from experiments.common import RunOptions
from experiments.run import run_experiment
from hw.auth import write_key_file

PRIOR = RigParams.default()
F = PRIOR.friction
#: the hidden rig: every identified quantity 10-20 % off the prior (frame mode +7 %: k +15 %)
HIDDEN = PRIOR.updated({
    "fine": {"k_N_per_m": PRIOR.fine.k_N_per_m * 0.88, "c_N_s_per_m": PRIOR.fine.c_N_s_per_m * 1.12,
             "K_af_N_per_V": PRIOR.fine.K_af_N_per_V * 1.14},
    "coarse": {"K_ac_N_per_V": PRIOR.coarse.K_ac_N_per_V * 1.12},
    "frame": {"k_N_per_m": PRIOR.frame.k_N_per_m * 1.15, "c_N_s_per_m": PRIOR.frame.c_N_s_per_m * 0.85},
    "floor": {"rms_m": PRIOR.floor.rms_m * 1.2},
    "friction": {k: getattr(F, k) * 0.85 for k in ("mean_N", "min_N", "max_N", "std_N")},
})
EMULATOR_SEED = 7


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(proc: subprocess.Popen, stream, text: str, timeout_s: float = 120.0) -> str:
    """Lines of ``stream`` until one holds ``text`` (imports and the plant take a while when busy)."""
    deadline = time.monotonic() + timeout_s
    seen = []
    while True:
        assert proc.poll() is None and time.monotonic() < deadline, "".join(seen)
        line = stream.readline()
        seen.append(line)
        if text in line:
            return "".join(seen)


@pytest.fixture(scope="module")
def hidden_key(tmp_path_factory):
    """The hidden rig's key file (hw/auth.py): its emulator's --key, its hosts' --rig-key."""
    path = tmp_path_factory.mktemp("key") / "rig.key"
    write_key_file(path)
    return path


@pytest.fixture(scope="module")
def hidden_rig(tmp_path_factory, hidden_key):
    """HOST:PORT of the emulated hidden rig (its config file is the test's secret)."""
    path = tmp_path_factory.mktemp("hidden") / "hidden.toml"
    path.write_text(HIDDEN.to_toml())
    port = _free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--config", str(path),
                             "--host", "127.0.0.1", "--port", str(port), "--seed", str(EMULATOR_SEED),
                             "--key", str(hidden_key)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(proc, proc.stdout, "listening")
    yield f"127.0.0.1:{port}"
    proc.terminate()
    proc.wait(timeout=10)


TWIN_TRIALS = 2


@pytest.fixture(scope="module")
def calibrated(hidden_rig, hidden_key, tmp_path_factory):
    """The whole command against the hidden rig: short plan, lock-step, armed; the twin check on
    TWIN_TRIALS moves a side (the fewest that give a spread; the default's figures are the benchmark's)."""
    out = tmp_path_factory.mktemp("cal")
    code = cli.main(["calibrate", "--rig", hidden_rig, "--arm", "--plan", "short", "--out", str(out),
                     "--rig-timeout", "5", "--rig-key", str(hidden_key), "--seed", "3", "--quiet",
                     "--twin-trials", str(TWIN_TRIALS)])
    folder = out / "calibrate"
    return code, folder, json.loads((folder / "result.json").read_text())


def _rel(est: float, true: float) -> float:
    return abs(est / true - 1)


# -- the full loop ---------------------------------------------------------------------------------
def test_calibrate_finds_the_hidden_rig(calibrated):
    code, folder, result = calibrated
    assert code == 0 and result["status"] == "completed", result["stopped"]
    p = RigParams.from_toml(folder / "calibrated.toml")  # --config reads it
    t = HIDDEN
    assert _rel(p.fine.k_N_per_m, t.fine.k_N_per_m) < 0.05
    assert _rel(p.fine.K_af_N_per_V, t.fine.K_af_N_per_V) < 0.05
    assert _rel(p.coarse.K_ac_N_per_V, t.coarse.K_ac_N_per_V) < 0.05
    assert _rel(p.fine.c_N_s_per_m, t.fine.c_N_s_per_m) < 0.15
    assert _rel(p.frame.mode_hz, t.frame.mode_hz) < 0.03
    assert _rel(p.floor.rms_m, t.floor.rms_m) < 0.25
    # friction: the rig's true friction under the stretch the moves mapped (its map is a seeded
    # random field: the mean of a stretch is not the law's mean_N)
    with np.load(folder / "friction_map.npz") as z:
        x = z["x_m"]
    truth = Plant(HIDDEN, seed=EMULATOR_SEED).friction_map
    assert _rel(p.friction.mean_N, float(np.mean([truth.breakaway_N(v) for v in x]))) < 0.10
    assert p.friction.coulomb_ratio == 1.0  # a pure-Coulomb rig is not given a Stribeck drop


def test_the_calibrated_file_and_result_say_what_was_identified_and_what_kept_its_prior(calibrated):
    _, folder, result = calibrated
    lines = [ln for ln in (folder / "calibrated.toml").read_text().splitlines() if "=" in ln and ln[0] != "#"]
    assert all("# identified" in ln or "# prior:" in ln for ln in lines)
    assert any(ln.startswith("tau_coil_s") and "# prior:" in ln for ln in lines)
    est = result["sim"]["estimates"]
    for key in ("fine.k_N_per_m", "fine.c_N_s_per_m", "fine.K_af_N_per_V", "coarse.K_ac_N_per_V",
                "friction.mean_N", "floor.rms_m", "frame.mode_hz", "frame.zeta", "sensor.noise_std_m"):
        assert set(est[key]) == {"estimate", "std", "prior", "unit"} and est[key]["std"] > 0, key
    assert est["fine.k_N_per_m"]["prior"] == PRIOR.fine.k_N_per_m
    assert "fine.tau_coil_s" in result["sim"]["kept"]
    assert set(result["versions"]) >= {"python", "mujoco", "numpy"}
    moves = result["records"]["moves"]
    assert len(moves) == 11 and all(m["reason"] == "completed" for m in moves)
    with np.load(folder / "records.npz") as z:
        assert list(z["moves"]) == [m["move"] for m in moves] and z["0/x_f"].size == moves[0]["ticks"]


def test_the_twin_reproduces_the_rig_and_the_recording_holds_both(calibrated):
    _, folder, result = calibrated
    twin = result["sim"]["twin"]
    agreement = {(a["move"], a["quantity"]): a for a in twin["agreement"]}
    quantities = ("max_abs_error_motion_m", "max_abs_rel_m")
    assert set(agreement) == {(m, q) for m in ("tr1", "tr2") for q in quantities}
    for a in agreement.values():
        assert abs(a["twin"] / a["rig"] - 1) <= 0.25, a
    rows = {(r["move"], r["quantity"]) for r in twin["table"]}
    assert ("tr2", "settling_10nm_s") in rows
    assert result["twin_trials"] == TWIN_TRIALS
    for move in ("tr1", "tr2"):  # each replay written only if kept, and said either way
        kept, verdict = twin[move]["replay"]["kept"], twin[move]["replay"]["verdict"]
        assert twin[move]["trials"] == TWIN_TRIALS
        assert verdict.startswith("replay kept: " if kept else "replay rejected: ")
        assert (folder / f"unexplained_{move}.npz").exists() == kept
        assert twin[move]["unexplained"]["file"] == (f"unexplained_{move}.npz" if kept else None)
    rec = read_recording(folder)
    for run in ("tr1_rig", "tr1_twin", "tr1_replay", "tr2_rig", "tr2_twin", "tr2_replay"):
        assert rec[f"{run}/e"].size > 1000 and np.all(np.isfinite(rec[f"{run}/rel"]))
    np.testing.assert_allclose(np.max(np.abs(rec["tr1_rig/rel"])), agreement["tr1", "max_abs_rel_m"]["rig"])
    assert "Tr1 r - x_f (rig, twin, replay) [nm]" in read_blueprint_views(folder)  # display units


def test_calibrate_ends_with_a_summary_and_a_verdict(calibrated):
    """The closing summary, from result.json: every identified parameter prior -> calibrated in its
    units, friction.g_rms_N explained, the twin's figures beside their tolerance, the switching gain
    the calibrated friction.max_N moves (as a design from calibrated.toml gives it), one verdict."""
    from dsa_mj.cli.calibrate_report import MEASURED_ONLY, summary
    from dsa_mj.units import reading

    _, folder, result = calibrated
    lines = summary(result).splitlines()
    text = "\n".join(lines)
    assert lines[-1] == ("verdict: twin agrees with the rig within +-25 % on Tr1, Tr2 (max |r - x_f| in "
                         "motion, max |x_f - x_c|)")
    for path, e in result["sim"]["estimates"].items():
        unit = "" if e["unit"] == "-" else e["unit"]
        row = next(line for line in lines if line.startswith(f"  {path} "))
        prior = "-" if path in MEASURED_ONLY else reading(e["prior"], unit)  # a measurement: no prior
        assert f" {prior} " in row and f" {reading(e['estimate'], unit)} " in row, row
    assert "friction.g_rms_N: the rms of the direction-independent force along the rail" in text
    for a in result["sim"]["twin"]["agreement"]:
        assert a["pass"]
    assert len(re.findall(r"\(tolerance \+-25 %\) PASS$", text, flags=re.M)) == 4
    # the hidden rig's friction is 15 % below the prior's: the switching gain of (26) moves with it
    [d] = result["sim"]["design"]
    p = RigParams.from_toml(folder / "calibrated.toml")
    assert d["calibrated"] == pytest.approx(make_design(params=p).smc.k_sw1_V, rel=1e-4)
    assert d["prior"] == pytest.approx(make_design(params=PRIOR).smc.k_sw1_V)
    moved = f"{reading(PRIOR.friction.max_N, 'N')} -> {reading(p.friction.max_N, 'N')}"
    assert f"design: friction.max_N {moved} moves the sliding mode's switching gain k_sw1 (26) from " in text
    assert not re.search(r"\de[-+]?\d", text), text


def test_the_verdict_names_what_differs_and_a_partial_run_gets_none():
    from dsa_mj.cli.calibrate_report import verdict

    agreement = [{"move": "tr1", "quantity": "max_abs_rel_m", "rig": 1e-4, "twin": 1.31e-4, "rel_error": 0.31,
                  "tolerance": 0.25, "pass": False},
                 {"move": "tr2", "quantity": "max_abs_rel_m", "rig": 1e-4, "twin": 1.1e-4, "rel_error": 0.1,
                  "tolerance": 0.25, "pass": True}]
    result = {"status": "completed", "sim": {"twin": {"agreement": agreement}}}
    assert verdict(result) == "twin differs: Tr1 max |x_f - x_c| +31.0 % (tolerance +-25 %)"
    assert verdict({**result, "sim": {"twin": {"agreement": []}}}) == "twin not checked (--no-twin)"
    stopped = {**result, "status": "stopped", "stopped": "twin check: tr2: tripped"}
    assert verdict(stopped) == "not complete (stopped: twin check: tr2: tripped); no verdict on the twin"


def test_the_example_lab_rig_file_reads_and_comments_every_key():
    """examples/lab_rig.toml, the README's calibration recipe's --prior: a valid rig file whose every
    key says what it is."""
    path = Path(__file__).resolve().parent.parent / "examples" / "lab_rig.toml"
    p = RigParams.from_toml(path)
    assert p.fine.m_f_kg == pytest.approx(0.7e-3, rel=1e-5) and p.coarse.m_c_kg == pytest.approx(8.5)
    keys = [line for line in path.read_text().splitlines() if "=" in line.split("#")[0]]
    assert len(keys) >= 25 and all("#" in line for line in keys)


def test_a_run_on_the_rig_designs_its_controllers_from_the_config(calibrated, hidden_rig, hidden_key,
                                                                  tmp_path):
    """dsa-mj run NAME --rig ... --config calibrated.toml: the controllers come from the config."""
    _, folder, _ = calibrated
    toml = folder / "calibrated.toml"
    out = run_experiment("fine_loop", RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True,
                                                 rig=hidden_rig, arm=True, rig_timeout_s=5.0, config=toml,
                                                 rig_key=hidden_key))
    ours = make_design(params=RigParams.from_toml(toml)).pid
    assert out["design"] == "rig"  # designed from the rig's parameters as configured
    assert out["sim"]["crossover_hz"] == ours.crossover_hz != make_design(params=PRIOR).pid.crossover_hz
    # the controller designed from the calibrated model meets Fig. 8's bounds on the rig
    sim = out["sim"]
    assert sim["measured_sensitivity_db_40hz"] < -60 and sim["measured_sensitivity_db_80hz"] < -40


# -- the identification experiments on the rig ------------------------------------------------------
def test_the_identification_experiments_measure_the_rig_through_its_interface(hidden_rig, hidden_key,
                                                                              tmp_path):
    opts = RunOptions(smoke=True, out=tmp_path, rerun="save", quiet=True, rig=hidden_rig, arm=True,
                      rig_timeout_s=5.0, rig_key=hidden_key)
    runs = {name: run_experiment(name, opts) for name in ("frequency_response", "floor_disturbance",
                                                          "friction", "fine_loop")}
    fit = runs["frequency_response"]["sim"]["fit"]
    assert _rel(fit["k_N_per_m"], HIDDEN.fine.k_N_per_m) < 0.05
    assert _rel(fit["K_af_N_per_V"], HIDDEN.fine.K_af_N_per_V) < 0.05
    assert _rel(fit["K_ac_N_per_V"], HIDDEN.coarse.K_ac_N_per_V) < 0.05
    assert _rel(runs["frequency_response"]["sim"]["coarse_mode_hz"], HIDDEN.frame.mode_hz) < 0.03
    assert runs["floor_disturbance"]["sim"]["x_f_pp_m"] > 0 and 0 < runs["friction"]["sim"]["mean_N"] < 60
    for name, r in runs.items():
        assert any("measured on the lab rig" in n for n in r["notes"]), name
        assert (tmp_path / name / "records.npz").exists() and (tmp_path / name / "recording.rrd").exists()
        # the rig paths' series (both heads' PSDs, the friction map, u_c -> x_c at rest) in their views' units
        assert_series_views_name_their_units(tmp_path / name / "recording.rrd")
        for c in r["checks"]:
            assert c["pass"] in (True, False, None) and (c["pass"] is not None or "not" in c["note"])
    # the checks that need the simulation's ground truth are kept, not evaluated
    fr = {c["name"]: c for c in runs["friction"]["checks"]}
    assert fr["push test reads the mapped breakaway force"]["pass"] is None
    assert runs["frequency_response"]["sim"]["fine_mode2_hz"] is None


@pytest.mark.parametrize("name", ["frequency_response", "floor_disturbance", "friction", "fine_loop"])
def test_identification_experiments_refuse_to_move_an_unarmed_rig(name, tmp_path, capsys):
    with pytest.raises(SystemExit, match="add --arm"):
        run_experiment(name, RunOptions(out=tmp_path, quiet=True, rig="127.0.0.1:9", smoke=True))
    assert cli.main(["run", name, "--rig", "127.0.0.1:9", "--smoke", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "moves it" in err


# -- bad input: one line, every measurement kept ---------------------------------------------------------
def test_calibrate_refuses_a_rig_without_arm_and_bad_arguments(tmp_path, capsys):
    assert cli.main(["calibrate", "--rig", "127.0.0.1:9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--arm" in err and "nothing was sent" in err
    assert not (tmp_path / "calibrate").exists()
    with pytest.raises(SystemExit) as e:  # refused as the command line is read (dsa_mj/cli/options.py)
        cli.main(["calibrate", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path)])
    assert e.value.code == 2 and "not found" in capsys.readouterr().err
    for bad in (["--seed", "-1"], ["--rig-timeout", "0"], ["--web-port", "65535"], ["--m-f-kg", "-1"],
                ["--m-c-kg", "nan"]):
        with pytest.raises(SystemExit) as e:
            cli.main(["calibrate", *bad, "--out", str(tmp_path)])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and len(err.splitlines()) == 1 and bad[0] in err, err
    with pytest.raises(SystemExit) as e:  # argparse: one or the other
        cli.main(["calibrate", "--rig", "127.0.0.1:9", "--config", str(tmp_path / "x.toml")])
    assert e.value.code == 2


def test_a_calibration_in_progress_locks_its_folder(tmp_path, capsys):
    from dsa_mj.runtime.runfolder import FolderLock

    _previous_calibration(tmp_path)
    with FolderLock(tmp_path / "calibrate.lock", str(tmp_path / "calibrate")):  # another calibrate's
        code = cli.main(["calibrate", "--out", str(tmp_path), "--no-twin", "--quiet", "--plan", "short"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "is in use by another run (pid" in err, err
    _assert_previous_calibration_intact(tmp_path)


def test_web_options_without_rerun_web_are_refused_in_one_line(tmp_path, capsys):
    for argv in (["calibrate", "--keep-serving"], ["run", "friction", "--web-port", "9000"],
                 ["run", "friction", "--rerun", "save", "--web-host", "0.0.0.0"]):
        assert cli.main([*argv, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "go with --rerun web" in err, err
    with pytest.raises(SystemExit) as e:
        cli.main(["view", "--port", "9090", str(tmp_path)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "dsa-mj view: error: --port and --host go with --web" in err
    assert not (tmp_path / "calibrate").exists() and not (tmp_path / "friction").exists()


def test_an_error_that_ends_calibrate_is_recorded_as_failed(tmp_path, monkeypatch):
    """Not "completed": result.json says failed and why; the error propagates (a bug keeps its
    traceback)."""
    from dsa_mj.identification import sequence

    def broken(*args, **kwargs):
        raise RuntimeError("the fit diverged")

    monkeypatch.setattr(sequence, "identify_rig", broken)
    with pytest.raises(RuntimeError, match="the fit diverged"):
        cli.main(["calibrate", "--out", str(tmp_path), "--quiet", "--plan", "short"])
    result = json.loads((tmp_path / "calibrate.failed" / "result.json").read_text())
    assert result["status"] == "failed" and result["error"] == "the fit diverged"
    assert not (tmp_path / "calibrate").exists()


PREVIOUS = "# the previous complete calibration\n"


def _previous_calibration(out):
    """A stand-in for the previous complete calibration in OUT/calibrate."""
    (out / "calibrate").mkdir(parents=True)
    (out / "calibrate" / "calibrated.toml").write_text(PREVIOUS)
    (out / "calibrate" / "result.json").write_text('{"status": "completed"}\n')


def _assert_previous_calibration_intact(out):
    assert (out / "calibrate" / "calibrated.toml").read_text() == PREVIOUS
    assert json.loads((out / "calibrate" / "result.json").read_text()) == {"status": "completed"}
    assert sorted(p.name for p in (out / "calibrate").iterdir()) == ["calibrated.toml", "result.json"]


def _stopped(tmp_path, capsys, argv) -> tuple[dict, str]:
    """A calibration the rig stops, over a previous complete one: set aside as calibrate.stopped,
    the previous one untouched."""
    _previous_calibration(tmp_path)
    code = cli.main(["calibrate", *argv, "--out", str(tmp_path), "--no-twin", "--quiet", "--plan", "short"])
    err = capsys.readouterr().err.strip()
    result = json.loads((tmp_path / "calibrate.stopped" / "result.json").read_text())
    assert code == 1 and result["status"] == "stopped" and len(err.splitlines()) == 1, err
    assert (tmp_path / "calibrate.stopped" / "records.npz").exists()
    assert (tmp_path / "calibrate.stopped" / "PARTIAL").exists() and "calibrate.stopped" in err
    _assert_previous_calibration_intact(tmp_path)
    return result, err


def test_a_rig_that_does_not_answer_stops_the_calibration_in_one_line(tmp_path, capsys, rig_key_file):
    result, err = _stopped(tmp_path, capsys, ["--rig", f"127.0.0.1:{_free_udp_port()}", "--arm",
                                              "--rig-key", str(rig_key_file)])
    assert "RESET" in err and result["stopped"] in err and result["sim"]["estimates"] == {}


@pytest.mark.parametrize("tick, where, why", [(3000, "fine FRF", "amplifier fault"),  # trips mid-move
                                              (1, "fine FRF", "")])  # its amplifier faults as it arms
def test_a_rig_that_trips_or_refuses_to_arm_stops_it_keeping_the_measurements(tmp_path, capsys, tick, where,
                                                                               why):
    from hw.emulator import Emulator
    from hw.faults import Fault, FaultKind

    key_file = tmp_path / "rig.key"
    with Emulator(Plant(PRIOR, seed=1), faults=[Fault(FaultKind.AMP_FAULT, tick, 0)],
                  key=write_key_file(key_file)) as em:
        result, err = _stopped(tmp_path, capsys, ["--rig", f"127.0.0.1:{em.address[1]}", "--arm",
                                                  "--rig-timeout", "5", "--rig-key", str(key_file)])
        assert not em.armed and em.applied == (0.0, 0.0)  # left disarmed at 0 V
    assert where in err and why in err
    first = result["records"]["moves"][0]
    assert first["move"].startswith(where) and first["reason"] != "completed"
    if tick > 1:
        assert tick - 100 < first["ticks"] < tick + 100
        with np.load(tmp_path / "calibrate.stopped" / "records.npz") as z:
            assert np.all(np.isfinite(z["0/x_f"])) and z["0/x_f"].size == first["ticks"]
    assert (tmp_path / "calibrate.stopped" / "partial.toml").exists()
    assert not (tmp_path / "calibrate.stopped" / "calibrated.toml").exists()


def test_ctrl_c_ends_the_calibration_keeping_every_measurement(tmp_path):
    """A real SIGINT to ``dsa-mj calibrate`` during its third move (a simulated rig from a config):
    the measurements are kept as calibrate.interrupted and the previous complete calibration stays
    whole in calibrate/ (before: the old calibrated.toml beside a new "interrupted" result.json)."""
    _previous_calibration(tmp_path)
    cfg = tmp_path / "rig.toml"
    cfg.write_text(HIDDEN.to_toml())
    argv = ["calibrate", "--config", str(cfg), "--plan", "short", "--no-twin", "--out", str(tmp_path)]
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _wait_for(proc, proc.stderr, "coarse FRF (sliding)")
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    _assert_previous_calibration_intact(tmp_path)
    folder = tmp_path / "calibrate.interrupted"
    assert (folder / "PARTIAL").exists()
    result = json.loads((folder / "result.json").read_text())
    assert result["status"] == "interrupted" and "interrupted" in result["stopped"]
    moves = result["records"]["moves"]
    assert [m["reason"] for m in moves] == ["completed", "completed", "interrupted"]
    estimates = result["sim"]["estimates"]
    assert "fine.k_N_per_m" in estimates and "coarse.K_ac_N_per_V" not in estimates
    text = (folder / "partial.toml").read_text()
    assert "PARTIAL" in text and "not measured: the sequence stopped" in text


# -- pieces ------------------------------------------------------------------------------------------
def test_effective_samples_of_white_and_correlated_profiles():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(20000)
    assert 0.9 < effective_samples(white) / white.size < 1.1
    rho = 0.9  # AR(1): n (1 - rho) / (1 + rho) independent samples
    ar = np.zeros(20000)
    for i in range(1, ar.size):
        ar[i] = rho * ar[i - 1] + rng.standard_normal()
    assert 0.8 < effective_samples(ar) / (ar.size * (1 - rho) / (1 + rho)) < 1.25


def _friction_only(ratio: float, spread: float) -> Identification:
    n = 8
    sliding = np.full(n, 18.0)
    brk = sliding * (ratio + spread * np.linspace(-1, 1, n))
    x = np.arange(0.01, 0.09, 1e-4)
    fmap = 18.0 + 5.0 * np.sin(x / 0.004)
    fr = FrictionResult(x_m=x, friction_N=fmap, g_N=np.zeros_like(x), mean_N=float(fmap.mean()),
                        std_N=float(fmap.std(ddof=1)), min_N=float(fmap.min()), max_N=float(fmap.max()),
                        start_x_m=np.linspace(0.02, 0.08, n), breakaway_N=brk, sliding_at_starts_N=sliding,
                        K_ac_N_per_V=51.0, m_c_kg=8.5, speed_m_per_s=0.05)
    return Identification(prior=PRIOR, m_f_kg=PRIOR.fine.m_f_kg, m_c_kg=PRIOR.coarse.m_c_kg, friction=fr)


def test_the_starts_bias_is_not_read_as_a_stribeck_drop_but_a_real_drop_is():
    assert calibrate(_friction_only(1.054, 0.01)).params.friction.coulomb_ratio == 1.0
    moved = calibrate(_friction_only(1.25, 0.01)).params.friction.coulomb_ratio
    assert math.isclose(moved, 1 / 1.25, rel_tol=0.01)


def test_the_verdict_judges_the_twin_as_used_and_says_when_the_replay_made_the_difference():
    """A kept replay that brings the twin within the tolerance the model alone misses: the verdict
    agrees and names the move whose replay made the difference; a replay that was not needed is not
    named."""
    from dsa_mj.cli.calibrate_report import verdict

    def entry(move, rel, alone, replay):
        return {"move": move, "quantity": "max_abs_error_motion_m", "rig": 1e-8, "twin": (1 + rel) * 1e-8,
                "rel_error": rel, "tolerance": 0.25, "pass": abs(rel) <= 0.25, "replay": replay,
                "twin_without_replay": (1 + alone) * 1e-8, "pass_without_replay": abs(alone) <= 0.25}

    result = {"status": "completed", "sim": {"twin": {"agreement": [entry("tr1", 0.04, -0.28, True),
                                                                    entry("tr2", 0.02, -0.10, True)]}}}
    assert verdict(result) == ("twin agrees with the rig within +-25 % on Tr1, Tr2 (max |r - x_f| in motion) "
                               "with the replayed unexplained force on Tr1 (the calibrated model alone does "
                               "not explain the rig there)")
    result["sim"]["twin"]["agreement"][0] = entry("tr1", 0.30, -0.28, True)
    assert verdict(result) == "twin differs: Tr1 max |r - x_f| in motion +30.0 % (tolerance +-25 %)"
