"""Hardware mode end to end: an experiment through the UDP driver and the safety supervisor
against the rig emulator (a separate process serving the MuJoCo plant in lock-step, loopback).
The identification experiments and ``dsa-mj calibrate`` on a rig: tests/test_calibrate_cmd.py."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from dsa_mj.record import read_recording
from experiments.common import RunOptions
from experiments.run import run_experiment


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def emulator(rig_key_file):
    port = _free_udp_port()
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


def _run(tmp_path, emulator, arm: bool) -> dict:
    rig, key = emulator
    return run_experiment("fast_positioning", RunOptions(seed=0, smoke=True, out=tmp_path, rerun="save",
                                                         quiet=True, rig=rig, arm=arm, rig_timeout_s=5.0,
                                                         rig_key=key))


def test_positioning_runs_on_the_emulated_rig_when_armed(tmp_path, emulator):
    out = _run(tmp_path, emulator, arm=True)
    rec = read_recording(tmp_path / "fast_positioning" / "recording.rrd")
    for run in ("tr1", "tr2"):
        e = rec[f"{run}/e"]
        assert len(e) > 1000 and np.all(np.isfinite(e))
        assert np.max(np.abs(e)) < 1e-6  # the move is tracked to below a micrometre
        assert np.ptp(rec[f"{run}/x_c"]) > 1e-4  # and the carriage moved
        assert np.all(rec[f"{run}/supervisor_ok"] == 1.0)
    assert out["sim"]["tr2"]["max_abs_rel_m"] < 1e-3
    # it ran in the compiled rig loop (hw/rigloop.py), which records what the OS granted it
    assert out["provenance"]["hardware"]["scheduling"]["sched_fifo"] == "not asked (lock-step target)"


def test_nothing_moves_without_arm(tmp_path, emulator):
    """Unarmed, the rig does not follow: the coarse force saturates, Tr1 stops and the run is
    "stopped" (experiments/run.py), kept as OUT/NAME.stopped, and Tr2 never starts."""
    from experiments.run import ExperimentStopped

    with pytest.raises(ExperimentStopped) as stopped:
        _run(tmp_path, emulator, arm=False)
    result = stopped.value.run.result
    assert result["status"] == "stopped" and result["runs"] == {"tr1": "coarse force saturated too long",
                                                                "tr2": "not started"}
    assert not (tmp_path / "fast_positioning").exists()
    rec = read_recording(tmp_path / "fast_positioning.stopped" / "recording.rrd")
    x_c = rec["tr1/x_c"]
    assert np.ptp(x_c) < 1e-6  # the carriage stays where it is (floor vibration only)
    assert np.max(np.abs(rec["tr1/u_c"])) > 0.01  # the controller still commands the move ...
    assert np.max(np.abs(rec["tr1/r"] - rec["tr1/x_f_meas"])) > 1e-4  # ... but the rig does not follow

