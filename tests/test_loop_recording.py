"""The loop's recording equals its result arrays tick for tick, across block boundaries, and a run
that fails half way still leaves every tick up to the fault (and the fault) in the file."""

from __future__ import annotations

import numpy as np
import pytest
from record_checks import assert_si

import dsa_mj.loop as loop
from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.loop import SIGNALS, LoopLimits, run_loop
from dsa_mj.params import RigParams
from dsa_mj.record import Recorder, read_events, read_recording
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import tr2

RIG = RigParams.default()


def assert_recorded(data: dict, prefix: str, res) -> None:
    for name in SIGNALS:
        assert_si(data[f"{prefix}/{name}"], res[name], err_msg=name)


class FailingController:
    """The DSA controller that raises an unexpected error at a given step (a bug, not a NaN)."""

    def __init__(self, design, fail_at: int):
        self._inner = DSAController(design)
        self._fail_at, self._calls = fail_at, 0

    def __getattr__(self, name):  # r_c, sigma, xhat_c, reset ... of the real controller
        return getattr(self._inner, name)

    def step(self, x_f, r, r_d, r_dd):
        if self._calls == self._fail_at:
            raise RuntimeError("controller bug")
        self._calls += 1
        return self._inner.step(x_f, r, r_d, r_dd)


def test_recording_equals_the_result_across_blocks(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "CHUNK", 300)  # several blocks and a partial last one in 1000 ticks
    with Recorder(tmp_path, "save", experiment="fast_positioning", runs=("tr2",)) as rec:
        res = run_loop(Plant(RIG, seed=2), DSAController(make_design(params=RIG)), tr2(t0_s=0.0), 0.05,
                       LoopLimits.from_rig(RIG), recorder=rec.run("tr2"))
    data = read_recording(tmp_path / "recording.rrd")
    np.testing.assert_array_equal(data["tr2/tick"], np.arange(res.ticks))
    assert_recorded(data, "tr2", res)


def test_a_run_that_raises_keeps_every_tick_and_the_fault(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "CHUNK", 300)
    with pytest.raises(RuntimeError, match="controller bug"):
        with Recorder(tmp_path, "save", experiment="fast_positioning", runs=("tr2",)) as rec:
            run_loop(Plant(RIG, seed=2), FailingController(make_design(params=RIG), fail_at=777),
                     tr2(t0_s=0.0), 0.05, LoopLimits.from_rig(RIG), recorder=rec.run("tr2"))
    data = read_recording(tmp_path / "recording.rrd")
    np.testing.assert_array_equal(data["tr2/tick"], np.arange(777))
    assert any("controller bug" in str(e) for e in read_events(tmp_path / "recording.rrd"))


def test_an_interrupted_compiled_run_records_every_tick_it_kept(tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "CHUNK", 300)
    calls = []

    def progress(line):  # Ctrl-C arrives during the third progress report
        calls.append(line)
        if len(calls) == 3:
            raise KeyboardInterrupt

    with Recorder(tmp_path, "save", experiment="fast_positioning", runs=("tr2",)) as rec:
        res = run_loop(Plant(RIG, seed=2), DSAController(make_design(params=RIG)), tr2(t0_s=0.0), 0.1,
                       LoopLimits.from_rig(RIG), recorder=rec.run("tr2"), progress=progress,
                       progress_every_s=0.01, engine="compiled")
    assert res.reason is loop.StopReason.INTERRUPTED and res.ticks == 3 * 200
    data = read_recording(tmp_path / "recording.rrd")
    np.testing.assert_array_equal(data["tr2/tick"], np.arange(res.ticks))
    assert_recorded(data, "tr2", res)
