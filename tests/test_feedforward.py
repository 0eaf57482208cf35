"""The learned feedforward (dsa_mj/loop/feedforward.py): every engine adds the table to the controller's
command, as a controller that adds it itself would (an independent path), bit for bit; the file
round-trips and a bad one is refused in one line."""

from __future__ import annotations

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.loop import LoopLimits, StopReason, run_loop
from dsa_mj.loop.feedforward import Feedforward, FeedforwardError, load_feedforward
from dsa_mj.params import RigParams
from dsa_mj.sim.linear_rig import LinearRig
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import tr1
from hw.driver import UdpRig
from hw.emulator import Emulator
from hw.safety import SupervisedRig

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
TICKS = 1500
DURATION_S = TICKS / RIG.fs_hz


def _table(seed=4, ticks=TICKS - 200) -> Feedforward:
    """A table shorter than the run (0 V after its end), mV on u_f and ~0.1 V on u_c, smooth."""
    rng = np.random.default_rng(seed)
    k = np.ones(50) / 50
    u_f = np.convolve(rng.standard_normal(ticks), k, "same") * 5e-2
    u_c = np.convolve(rng.standard_normal(ticks), k, "same") * 1.0
    return Feedforward(RIG.fs_hz, u_f, u_c, {"test": True})


class AddsItself:
    """The paper's controller, and the table added by the controller itself (the independent path)."""

    def __init__(self, inner: DSAController, ff: Feedforward):
        self.inner, self.table, self.n = inner, ff.table(RIG.fs_hz, TICKS), 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, x_f0=0.0):
        self.inner.reset(x_f0)
        self.n = 0

    def step(self, x_f, r, r_d, r_dd):
        u_f, u_c = self.inner.step(x_f, r, r_d, r_dd)
        n, self.n = self.n, self.n + 1
        return u_f + self.table[0, n], u_c + self.table[1, n]


def _same_rows(a, b):
    assert a.ticks == b.ticks == TICKS
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_the_engines_add_the_table_as_the_controller_would(design, engine):
    ff = _table()
    traj = tr1(t0_s=0.01)
    ref = run_loop(Plant(RIG, seed=2), AddsItself(DSAController(design), ff), traj, DURATION_S, LIMITS,
                   engine="python")
    got = run_loop(Plant(RIG, seed=2), DSAController(design), traj, DURATION_S, LIMITS, engine=engine,
                   feedforward=ff)
    none = run_loop(Plant(RIG, seed=2), DSAController(design), traj, DURATION_S, LIMITS, engine=engine)
    assert got.reason is StopReason.COMPLETED
    _same_rows(ref, got)
    assert np.max(np.abs(got["e"] - none["e"])) > 1e-9  # the table moved the rig


def test_the_rig_loop_adds_the_table_as_the_python_engine(design):
    """Through the driver in lock-step: the compiled rig loop and the Python engine, the same rows."""
    ff = _table(seed=5)
    out = {}
    for engine in ("python", "compiled"):
        with Emulator(LinearRig(RIG, seed=3), seed=1) as em:
            srig = SupervisedRig(UdpRig(*em.address, key=em.key, params=RIG, allow_arm=True, timeout_s=2.0),
                                 realtime=False)
            try:
                out[engine] = run_loop(srig, DSAController(design), tr1(t0_s=0.005), DURATION_S, LIMITS,
                                       arm=True, engine=engine, feedforward=ff)
            finally:
                srig.close()
    _same_rows(out["python"], out["compiled"])
    np.testing.assert_allclose(out["compiled"]["u_c"][:10] - ff.u_c_V[:10], 0.0, atol=1e-3)  # at rest: ~ff


def test_the_file_round_trips_and_a_bad_one_is_refused_in_one_line(tmp_path):
    ff = _table()
    path = ff.save(tmp_path / "ff.npz")
    back = load_feedforward(path)
    np.testing.assert_array_equal(back.u_f_V, ff.u_f_V)
    np.testing.assert_array_equal(back.u_c_V, ff.u_c_V)
    assert back.fs_hz == ff.fs_hz and back.about == {"test": True}
    table = back.table(RIG.fs_hz, ff.ticks + 10)
    assert table.shape == (2, ff.ticks + 10) and not table[:, ff.ticks:].any()
    with pytest.raises(FeedforwardError, match="sampled at 20000 Hz, the rig at 10000 Hz"):
        back.table(10e3, 10)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    for name, match in (("missing.npz", "no such feedforward file"), ("other.npz", "not a feedforward file"),
                        ("junk.npz", "not a readable feedforward file")):
        with pytest.raises(FeedforwardError, match=match) as err:
            load_feedforward(tmp_path / name)
        assert "\n" not in str(err.value) and name in str(err.value)
    with pytest.raises(FeedforwardError, match="non-finite"):
        Feedforward(RIG.fs_hz, np.array([np.nan]), np.zeros(1))
