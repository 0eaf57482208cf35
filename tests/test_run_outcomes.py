"""A run that did not complete is never "complete": a loop run that stops early (an end stop, a trip,
a rig fault during the experiment) makes the result "stopped", its checks not evaluated, the stop
message in result.json and on stderr, exit code 1, the measurements kept as OUT/NAME.stopped and
the previous OUT/NAME untouched (experiments/run.py, experiments/common.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass

import pytest

from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from experiments.common import RunOptions
from experiments.run import ExperimentStopped, execute_experiment
from hw.safety import RigFault, SupervisedRig, TripReason

NAME = "fast_positioning"
#: a fine stroke of 10 um (the smallest a config may give): Tr1 hits the end stop within 0.1 s
TINY_STROKE = "[fine]\nstroke_m = 1e-5\n"


def _previous_run(out):
    """A stand-in for the previous complete run in OUT/NAME."""
    prev = out / NAME
    prev.mkdir(parents=True)
    (prev / "result.json").write_text('{"status": "complete"}\n')
    return prev


def _assert_stopped(out, result, stopped_run: str, words: str):
    assert result["status"] == "stopped"
    assert all(c["pass"] is None and c["status"] == "not evaluated" for c in result["checks"])
    assert set(result["stopped"]) == {stopped_run} and words in result["stopped"][stopped_run]
    assert result["runs"]["tr2"] == "not started"  # nothing starts after a stopped run
    kept = out / f"{NAME}.stopped"
    assert json.loads((kept / "result.json").read_text()) == result
    assert (kept / "PARTIAL").exists()
    assert json.loads((out / NAME / "result.json").read_text()) == {"status": "complete"}  # untouched


def test_a_run_that_stops_early_is_stopped_exit_1_kept_aside(tmp_path):
    out = tmp_path / "out"
    _previous_run(out)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_STROKE)
    p = subprocess.run([sys.executable, "-m", "dsa_mj.cli", "run", NAME, "--smoke", "--out", str(out),
                        "--config", str(config)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    result = json.loads((out / f"{NAME}.stopped" / "result.json").read_text())
    _assert_stopped(out, result, "tr1", "end stop at tick")
    assert result["runs"]["tr1"] == "fine actuator at its end stop"
    line = [x for x in p.stderr.splitlines() if "checks not evaluated" in x]
    assert len(line) == 1 and result["stopped"]["tr1"] in line[0] and f"{NAME}.stopped" in line[0]
    assert (out / f"{NAME}.stopped" / "recording.rrd").stat().st_size > 0  # the ticks up to the stop


class FaultyPlant(Plant):
    """A plant whose link fails like a UDP rig's: at ``step`` number ``at_step`` (a RigFault), or at
    the reset of its ``at_reset``-th rig (counted across rigs by the options that build them)."""

    at_step: int | None = None

    def kernel_arrays(self):
        return None  # the Python engine (behind the supervisor it is anyway)

    def step(self, u_f, u_c):
        if self.at_step is not None and self.tick >= self.at_step:
            raise RigFault(TripReason.LINK_LOST, self.tick, "no frame from the target for 0.5 s")
        return super().step(u_f, u_c)


@dataclass
class FaultyRigOptions(RunOptions):
    at_step: int | None = None
    at_reset: int | None = None
    made: int = 0

    def make_rig(self, params: RigParams, seed: int, trial: int = 0):
        self.made += 1
        if self.at_reset is not None and self.made >= self.at_reset:
            fault = RigFault(TripReason.LINK_LOST, 0, "the target does not answer RESET")

            class Dead(Plant):
                def kernel_arrays(self):
                    return None

                def reset(self, x_c0=0.0):
                    raise fault
            return Dead(params, seed=seed, trial=trial)
        if self.at_step is None:
            return Plant(params, seed=seed, trial=trial)
        plant = FaultyPlant(params, seed=seed, trial=trial)
        plant.at_step = self.at_step
        return SupervisedRig(plant)


def _options(out, **kw) -> FaultyRigOptions:
    return FaultyRigOptions(seed=0, smoke=True, out=out, rerun="off", quiet=True, figures=False, **kw)


def test_a_rig_fault_during_a_run_trips_it_and_the_result_is_stopped(tmp_path):
    out = tmp_path / "out"
    _previous_run(out)
    with pytest.raises(ExperimentStopped) as e:
        execute_experiment(NAME, _options(out, at_step=400))
    _assert_stopped(out, e.value.run.result, "tr1", "link_lost")
    assert e.value.run.result["runs"]["tr1"] == "safety supervisor tripped"
    assert "tr1" in str(e.value)


def test_a_rig_fault_between_runs_is_not_a_user_error(tmp_path):
    """The rig dies after Tr1 completed: Tr2's reset fails. Tr1's record is kept and the message
    names Tr2 (before the fix: exit 2 as if nobody served the rig, and Tr1's record deleted)."""
    out = tmp_path / "out"
    _previous_run(out)
    opts = _options(out, at_reset=2)
    with pytest.raises(ExperimentStopped) as e:
        execute_experiment(NAME, opts)
    result = e.value.run.result
    assert result["status"] == "stopped" and result["runs"]["tr1"] == "completed"
    assert result["runs"]["tr2"] == "rig fault" and "does not answer RESET" in result["stopped"]["tr2"]
    assert "tr2" in str(e.value)
    assert all(c["pass"] is None for c in result["checks"])
    assert json.loads((out / NAME / "result.json").read_text()) == {"status": "complete"}


def test_a_rig_nobody_serves_is_still_a_user_error(tmp_path):
    """A RigFault at the very first reset: nothing was measured; the user's to fix (exit 2)."""
    out = tmp_path / "out"
    with pytest.raises(RigFault):
        execute_experiment(NAME, _options(out, at_reset=1))
    assert not (out / f"{NAME}.stopped").exists()


def test_a_sweep_task_whose_run_stops_is_stored_as_stopped_not_as_a_pass(tmp_path):
    from dsa_mj.sweep.run import STOPPED, execute_task
    from dsa_mj.sweep.spec import Task

    config = tmp_path / "tiny.toml"
    config.write_text(TINY_STROKE)
    rig = RigParams.from_toml(config)
    task = Task("t0", NAME, 0, True, "rig", (("fine.stroke_m", 1e-5),), rig, rig)
    row = execute_task(task)
    assert row["status"] == STOPPED and "end stop" in row["error"]
    assert not any(k.startswith(("check.", "row.")) for k in row)  # nothing that a claim could count as met


# -- a full disk -------------------------------------------------------------------------------

def _run_on_a_full_disk(out, limit_bytes: int) -> subprocess.CompletedProcess:
    """``dsa-mj run NAME --smoke`` with every file limited to ``limit_bytes`` (RLIMIT_FSIZE, SIGXFSZ
    ignored: each write past it fails with EFBIG, as rerun's file sink and every other writer see a
    disk that is full)."""
    import resource
    import signal

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "dsa_mj.cli", "run", NAME, "--smoke", "--out", str(out)],
                          preexec_fn=limit, capture_output=True, text=True, timeout=150)


def _lines(stderr: str) -> list[str]:
    """stderr without rerun's own log lines and the progress lines."""
    return [x for x in stderr.splitlines() if x.strip() and "re_" not in x and not x.startswith(f"[{NAME}]")]


def test_a_full_disk_ends_the_run_in_one_line_and_keeps_the_previous_run(tmp_path):
    out = tmp_path / "out"
    _previous_run(out)
    p = _run_on_a_full_disk(out, 150_000)  # the recording (~600 kB) does not fit
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = _lines(p.stderr)
    assert len(lines) == 1 and lines[0].startswith("dsa-mj: cannot write the run ")
    assert "recording.rrd" in lines[0] and "is the disk full?" in lines[0]
    assert json.loads((out / NAME / "result.json").read_text()) == {"status": "complete"}
    kept = list(out.glob(f".{NAME}.partial-*"))
    assert len(kept) == 1 and (kept[0] / "PARTIAL").exists()  # what was written is kept, marked
    # the next run on that disk: one line too (now the result.json does not fit either)
    p = _run_on_a_full_disk(out, 100)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(_lines(p.stderr)) == 1 and _lines(p.stderr)[0].startswith("dsa-mj: cannot ")
    assert json.loads((out / NAME / "result.json").read_text()) == {"status": "complete"}


def test_closing_a_recording_never_waits_unbounded(tmp_path, monkeypatch):
    """rerun's flush waits forever by default (a sink stuck on a full tmpfs hung the run beyond
    Ctrl-C): the recorder bounds it, and a flush that does not finish is one line."""
    import math

    import numpy as np
    import rerun as rr

    from dsa_mj.loop import SIGNALS
    from dsa_mj.record import Recorder
    from dsa_mj.record.writer import RecordingError

    waits = []
    real_flush = rr.RecordingStream.flush

    def stuck_flush(self, *, timeout_sec: float = 1e38):
        waits.append(timeout_sec)
        if timeout_sec == 0.0:
            return real_flush(self, timeout_sec=0.0)
        assert math.isfinite(timeout_sec) and timeout_sec <= 60, "an unbounded wait would hang here"
        raise RuntimeError("Flush timed out: the sink did not answer")  # what rerun raises at the timeout

    monkeypatch.setattr(rr.RecordingStream, "flush", stuck_flush)
    rec = Recorder(tmp_path, "save", experiment="x", fs=20000)
    rec.append_block(0, np.zeros((100, len(SIGNALS))))
    with pytest.raises(RecordingError) as e:
        rec.close()
    assert str(e.value).startswith("recording.rrd: Flush timed out") and "\n" not in str(e.value)
    assert any(0 < w <= 60 for w in waits)
