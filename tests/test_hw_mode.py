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
    """Unarmed, the run is refused before anything is sent (RigOptions.require_arm: one line, exit 2).
    Before: it ran with 0 V outputs, the coarse force saturated and Tr1 stopped 4.59 mm off, the
    "stopped" result not saying that nothing was armed."""
    rig, _ = emulator
    with pytest.raises(SystemExit) as refused:
        _run(tmp_path, emulator, arm=False)
    assert refused.value.code == (f"fast_positioning: running on a lab rig moves it; add --arm to allow that "
                                  f"(nothing was sent to {rig})")
    assert not list(tmp_path.glob("*fast_positioning*"))  # no run folder, no partial one
