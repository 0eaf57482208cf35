"""Your own controller in every command (experiments/user_controller.py, docs/your-controller.md):
``--controller FILE.py:NAME`` on the simulated rig and, unchanged, on the emulated lab rig; the
``[controller]`` table of a config; the controller's own signals in the recording and the export;
and the refusals, each one line with exit code 2 before anything moves (a lab rig without
``--arm`` among them)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dsa_mj.cli import main as cli
from dsa_mj.params import ConfigError, load_rig_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "python_controller.py"
MAKE = f"{EXAMPLE}:make"

BAD = '''
class NoRc:
    sigma = xhat_c = 0.0
    def reset(self, x_f0=0.0): pass
    def step(self, x_f, r, r_d, r_dd): return 0.0, 0.0

class Junk(NoRc):
    r_c = 0.0
    def step(self, x_f, r, r_d, r_dd): return float("nan"), 0.0

class Raises(NoRc):
    r_c = 0.0
    def step(self, x_f, r, r_d, r_dd): raise ZeroDivisionError("boom")

class BadSignals(NoRc):
    r_c = 0.0
    recorded_signals = (("u_x", "V"),)  # no such attribute

def no_rc(design, **params): return NoRc()
def junk(design, **params): return Junk()
def raises(design, **params): return Raises()
def bad_signals(design, **params): return BadSignals()
def strict(design): return Raises()
'''


@pytest.fixture
def bad_file(tmp_path) -> Path:
    path = tmp_path / "bad_controllers.py"
    path.write_text(BAD)
    return path


def _one_line_exit_2(argv: list, capsys) -> str:
    """Run ``dsa-mj ARGV``: exit code 2 (returned or argparse's SystemExit) and one line on stderr."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    return err.strip()


def _refused(tmp_path, capsys, *argv) -> str:
    out = tmp_path / "out"
    err = _one_line_exit_2(["run", "fast_positioning", "--smoke", "--out", out, "--rerun", "off", *argv],
                           capsys)
    assert not out.exists() or not any(out.iterdir())  # no run folder left behind
    return err


def test_a_lab_rig_without_arm_is_refused_before_anything_is_sent(tmp_path, capsys):
    """Before: the run went through with 0 V outputs and ended "coarse force saturated too long"
    4.59 mm off, without saying that nothing was armed. The port here is served by nobody: a
    refusal that came after a send would be a rig fault instead."""
    err = _refused(tmp_path, capsys, "--rig", "127.0.0.1:9")
    assert err == ("dsa-mj: fast_positioning: running on a lab rig moves it; add --arm to allow that "
                   "(nothing was sent to 127.0.0.1:9)")
    err = _one_line_exit_2(["reproduce", "--smoke", "--out", tmp_path / "r", "--rig", "127.0.0.1:9"], capsys)
    assert "reproduce: running on a lab rig moves it; add --arm" in err


@pytest.mark.parametrize("spec, needle", [
    ("foo", "argument --controller: 'foo': expected MODULE:NAME or FILE.py:NAME"),
    ("no_such_file.py:make", "no_such_file.py not found"),
    (f"{EXAMPLE}:nope", "has no 'nope'; it defines BlendedDualStage, make"),
    ("no.such.module:make", "no module 'no.such.module' on the path"),
])
def test_a_controller_that_cannot_be_found_is_one_line(tmp_path, capsys, spec, needle):
    assert needle in _refused(tmp_path, capsys, "--controller", spec)


@pytest.mark.parametrize("name, needle", [
    ("no_rc", "the NoRc that no_rc() returned has no r_c: the loop needs reset(x_f0), step("),
    ("junk", "step(x_f=0.05, r=0.05, r_d=0.0, r_dd=0.0) at probe tick 0 returned (nan, 0.0), not two finite"),
    ("raises", "at probe tick 0 raised ZeroDivisionError: boom"),
    ("bad_signals", "BadSignals.recorded_signals"),
])
def test_a_controller_without_a_member_or_failing_its_probe_is_one_line(tmp_path, capsys, bad_file, name,
                                                                         needle):
    assert needle in _refused(tmp_path, capsys, "--controller", f"{bad_file}:{name}")


def test_a_factory_refusing_the_config_params_is_one_line(tmp_path, capsys, bad_file):
    config = tmp_path / "rig.toml"
    config.write_text("[controller]\ngain = 2.0\n")
    err = _refused(tmp_path, capsys, "--controller", f"{bad_file}:strict", "--config", config)
    assert "strict(design, gain=2.0) raised TypeError" in err


def test_experiments_about_the_paper_own_design_refuse_a_controller(tmp_path, capsys):
    for name in ("control_comparison", "sliding_mode"):
        err = _one_line_exit_2(["run", name, "--smoke", "--out", tmp_path, "--rerun", "off", "--controller",
                                MAKE], capsys)
        assert err.startswith(f"dsa-mj: {name} takes no --controller")
        assert "these run yours: fast_positioning" in err
    spec = tmp_path / "s.toml"
    spec.write_text('experiment = "sliding_mode"\nsmoke = true\n')
    err = _one_line_exit_2(["sweep", spec, "--out", tmp_path / "sw", "--controller", MAKE], capsys)
    assert "sliding_mode takes no --controller" in err


def test_the_controller_table_of_a_config_is_its_params_not_the_rig(tmp_path):
    from dsa_mj.design import make_design
    from experiments.user_controller import load

    path = tmp_path / "rig.toml"
    path.write_text("[fine]\nk_N_per_m = 43.0\n[controller]\nalpha = 0.7\ndecoupling_lpf = false\n")
    config = load_rig_config(path)
    assert config.controller == {"alpha": 0.7, "decoupling_lpf": False}
    assert config.params.fine.k_N_per_m == 43.0 and "controller" not in config.params.to_dict()
    ctrl = load(MAKE, config.controller).build(make_design(params=config.params))
    assert ctrl.alpha == 0.7 and ctrl.lpf == 0.0
    path.write_text("controller = 3\n")
    with pytest.raises(ConfigError, match="'controller' must be a table"):
        load_rig_config(path)


def test_run_loop_refuses_a_controller_lacking_a_member_before_touching_the_rig():
    from dsa_mj.loop import LoopLimits, run_loop
    from dsa_mj.loop.interface import ControllerInterfaceError
    from dsa_mj.trajectory.moves import tr1

    class Untouchable:
        fs = 20000.0

        def reset(self, x_c0=0.0):
            raise AssertionError("the rig was touched")

    class NoSigma:
        r_c = xhat_c = 0.0

        def reset(self, x_f0=0.0): ...

        def step(self, x_f, r, r_d, r_dd):
            return 0.0, 0.0

    with pytest.raises(ControllerInterfaceError, match="has no sigma: the loop needs"):
        run_loop(Untouchable(), NoSigma(), tr1(), 0.01, LoopLimits(250.0, 51.0, 1e-3))


def _check_run(out: Path, rig: bool) -> dict:
    """result.json names the controller (label, file, hash); the recording holds the example's own
    signals with their units, read back and exported in SI."""
    from dsa_mj.record import export, read_recording

    run = out / "fast_positioning"
    result = json.loads((run / "result.json").read_text())
    assert result["status"] == "complete" and result["controller"] == MAKE
    mine = result["provenance"]["controller"]
    assert mine["file"] == str(EXAMPLE) and mine["name"] == "make"
    assert mine["sha256"] == hashlib.sha256(EXAMPLE.read_bytes()).hexdigest()
    rec = read_recording(run)
    for r in ("tr1", "tr2"):
        assert rec[f"{r}/u_pid"].shape == rec[f"{r}/e"].shape and np.all(np.isfinite(rec[f"{r}/u_pid"]))
        assert np.all(np.isfinite(rec[f"{r}/f_dec"])) and np.ptp(rec[f"{r}/f_dec"]) > 0
        assert np.max(np.abs(rec[f"{r}/e"])) < 1e-6  # the move is tracked to below a micrometre
        assert np.ptp(rec[f"{r}/x_c"]) > 1e-4  # and the carriage moved
        if rig:
            assert np.all(rec[f"{r}/supervisor_ok"] == 1.0)
    [npz] = export(run, "npz", output=out / "x.npz")
    with np.load(npz) as z:
        units = json.loads(str(z["units"]))
        np.testing.assert_array_equal(z["tr1/u_pid"], rec["tr1/u_pid"])
    assert units["tr1/u_pid"] == "V" and units["tr1/f_dec"] == "N" and units["tr1/e"] == "m"
    return result


def test_your_controller_file_on_the_simulated_rig(tmp_path, capsys):
    config = tmp_path / "mine.toml"
    config.write_text("[controller]\nalpha = 0.5\n")
    argv = ["run", "fast_positioning", "--smoke", "--out", tmp_path / "out", "--controller", MAKE,
            "--config", config]
    assert cli.main([str(a) for a in argv]) == 0
    assert f"== fast_positioning, controller {MAKE} ==" in capsys.readouterr().out
    result = _check_run(tmp_path / "out", rig=False)
    assert result["provenance"]["controller"]["params"] == {"alpha": 0.5}
    # the example is the paper's controller written out from its blocks: the same run, tick for tick
    paper = tmp_path / "paper"
    assert cli.main([str(a) for a in ["run", "fast_positioning", "--smoke", "--out", paper, "--rerun", "off",
                                      "--quiet"]]) == 0
    theirs = json.loads((paper / "fast_positioning" / "result.json").read_text())["sim"]
    for r in ("tr1", "tr2"):
        for key in ("max_abs_error_motion_m", "max_abs_rel_m", "max_force_N", "static_pp_m"):
            assert result["sim"][r][key] == pytest.approx(theirs[r][key], rel=1e-9, abs=1e-15), (r, key)


@pytest.fixture
def lockstep(rig_key_file, free_udp_port):
    """``dsa-mj rig emulate --mode lockstep`` in a process of its own; yields (HOST:PORT, key file)."""
    port = free_udp_port
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--host", "127.0.0.1",
                             "--port", str(port), "--mode", "lockstep", "--seed", "0",
                             "--key", str(rig_key_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120.0  # imports and the plant's construction, on a busy machine
    line = ""
    while "listening" not in line:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        line = proc.stdout.readline()
    yield f"127.0.0.1:{port}", rig_key_file
    proc.terminate()
    proc.wait(timeout=10)


def test_the_same_controller_file_unchanged_on_the_emulated_rig(tmp_path, capsys, lockstep):
    rig, key = lockstep
    common = ["run", "fast_positioning", "--smoke", "--controller", MAKE, "--rig", rig, "--rig-key", key,
              "--rig-timeout", "5"]
    err = _one_line_exit_2([*common, "--out", tmp_path / "unarmed"], capsys)  # first: not armed
    assert err.endswith(f"add --arm to allow that (nothing was sent to {rig})")
    assert cli.main([str(a) for a in [*common, "--arm", "--out", tmp_path / "out", "--quiet"]]) == 0
    _check_run(tmp_path / "out", rig=True)


def test_the_script_of_docs_your_controller_runs(capsys, monkeypatch):
    """docs/your-controller.md, section 5: the script's block, as written (from the repository root)."""
    import re

    monkeypatch.syspath_prepend(str(ROOT))
    text = (ROOT / "docs" / "your-controller.md").read_text()
    script = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "run_loop(Plant(" in b)
    scope: dict = {}
    exec(compile(script, "docs/your-controller.md", "exec"), scope)
    result = scope["result"]
    assert result.completed and result.controller_units == {"u_pid": "V", "f_dec": "N"}
    assert result.controller_signals["u_pid"].shape == (result.ticks,)
    assert abs(result["e"][-2000:]).max() < 50e-9  # at rest after Tr2, within tens of nm


def test_a_sweep_runs_your_controller_in_every_task_and_its_ids_say_so(tmp_path, monkeypatch):
    """dsa-mj sweep --controller: the spec's config's [controller] table as the params, the task ids
    (and so the stored results) distinct from the paper's controller's, the row naming it."""
    from dsa_mj.sweep.run import execute_task
    from dsa_mj.sweep.spec import load_spec, with_controller

    (tmp_path / "mine.toml").write_text("[controller]\nalpha = 0.5\n")
    path = tmp_path / "s.toml"
    path.write_text('experiment = "fast_positioning"\nsmoke = true\nseeds = [0, 1]\nconfig = "mine.toml"\n')
    spec = load_spec(path)
    paper = spec.tasks()
    mine = with_controller(spec, MAKE).tasks()
    assert {t.task_id for t in paper}.isdisjoint(t.task_id for t in mine)
    monkeypatch.chdir(ROOT)  # named relative to where the sweep runs: the workers get the absolute file
    again = with_controller(spec, "examples/python_controller.py:make").tasks()
    assert [t.task_id for t in again] == [t.task_id for t in mine]
    assert all(t.controller == MAKE and dict(t.controller_params) == {"alpha": 0.5} for t in mine)
    row = execute_task(mine[0])
    assert row["status"] == "ok" and row["controller"] == MAKE, row["error"]
    assert row["tr1.max_abs_rel_m"] < 1e-3
    assert execute_task(paper[0])["controller"] is None


def test_reproduce_with_your_controller_runs_only_those_that_take_one(tmp_path, monkeypatch, capsys):
    """The jobs handed to the workers: fast_positioning only; the other experiments' rows say why
    they were not run (the workers themselves are those of tests/test_reproduce.py)."""
    from dsa_mj.cli import reproduce as rp

    handed: list = []
    monkeypatch.setattr(rp, "run_jobs", lambda jobs, options, workers=rp.WORKERS: handed.extend(jobs) or [])
    from experiments.common import RunOptions

    code = rp.reproduce(RunOptions(out=tmp_path, smoke=True, rerun="off", controller=MAKE), seeds=[0, 1])
    assert {j.name for j in handed} == {"fast_positioning"} and len(handed) == 2
    report = (tmp_path / "report.md").read_text()
    for name in ("control_comparison", "sliding_mode", "fine_loop", "friction"):
        line = next(line for line in report.splitlines() if line.startswith(f"| {name} "))
        assert f"not run with --controller {MAKE}" in line
    assert code == 0 and f"reproduce: controller {MAKE}" in capsys.readouterr().err


def test_a_file_on_the_path_is_the_module_an_ordinary_import_gives(monkeypatch, tmp_path):
    """numba's cache (cache=True) names a compiled function's module: a controller file loaded under
    another name than its ordinary import poisoned the cache for that import (examples/
    compiled_controller.py: "No module named dsa_mj_user_controller_..." at the next test's import)."""
    from experiments.user_controller import file_module_name, load

    monkeypatch.syspath_prepend(str(ROOT))
    import examples.python_controller as ordinary

    assert load(MAKE).factory is ordinary.make
    outside = tmp_path / "mine.py"
    outside.write_text("def make(design, **params):\n    return None\n")
    monkeypatch.chdir(tmp_path)
    assert file_module_name(outside.resolve()) == "mine"  # from the working folder: its own name, stable
    monkeypatch.chdir(ROOT)
    name = file_module_name(outside.resolve())
    assert name.startswith("dsa_mj_user_controller_") and name == file_module_name(outside.resolve())
