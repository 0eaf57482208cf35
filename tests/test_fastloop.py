"""The compiled loop (dsa_mj/fastloop.py) against the Python loop: the same run, tick for tick.

Both loops call the same plant and controller kernels, so everything must agree exactly: every
signal of every tick, the stop reason, its message and the tick it names, for each way a run ends.
The plant's per-block arrays are shortened so that the refills inside a run are crossed too.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

import dsa_mj.plant as plant_module
from dsa_mj import fastloop
from dsa_mj.control import fused
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.design import make_design
from dsa_mj.loop import SIGNALS, LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.plant import Plant
from dsa_mj.trajectory import tr1, tr2

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
DESIGN = make_design(rig=RIG)


@dataclass
class Profile:
    """A reference given per tick by a function of t (s) -> (r, r', r'') arrays."""

    fn: object

    def evaluate(self, t):
        r, r_d, r_dd = self.fn(np.asarray(t, dtype=float))
        return np.broadcast_to(r, t.shape), np.broadcast_to(r_d, t.shape), np.broadcast_to(r_dd, t.shape)


def _both(make_controller, trajectory, duration_s, limits=LIMITS, seed=1, tweak=None):
    out = {}
    for engine in ("python", "compiled"):
        plant, ctrl = Plant(RIG, seed=seed), make_controller()
        ctrl.reset(0.0)
        if tweak is not None:
            tweak(ctrl)
        res = run_loop(plant, ctrl, trajectory, duration_s, limits, x_c0=0.0, engine=engine)
        out[engine] = (res, plant, ctrl)
    return out["python"], out["compiled"]


def _assert_same(py, cc):
    (a, pa, ca), (b, pb, cb) = py, cc
    assert (a.reason, a.message, a.ticks) == (b.reason, b.message, b.ticks)
    for name in SIGNALS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert pa.tick == pb.tick
    np.testing.assert_array_equal(pa.data.qpos, pb.data.qpos)
    np.testing.assert_array_equal(ca.state, cb.state)
    ma, mb = pa.measurement(), pb.measurement()
    assert (ma.tick, ma.x_f, ma.x_c, ma.lock_f) == (mb.tick, mb.x_f, mb.x_c, mb.lock_f)


@pytest.fixture(autouse=True)
def short_blocks(monkeypatch):
    monkeypatch.setattr(plant_module, "BLOCK", 97)  # refills every 97 ticks: several per run


@pytest.mark.parametrize("controller", [DSAController, BenchmarkController])
def test_completed_runs_agree_tick_for_tick(controller):
    py, cc = _both(lambda: controller(DESIGN), tr1(t0_s=0.002), 0.03)
    assert py[0].completed
    assert np.ptp(py[0]["r"]) > 1e-5  # the reference moved: not a trivial run
    _assert_same(py, cc)


def test_a_long_minimum_jerk_run_agrees(monkeypatch):
    monkeypatch.setattr(plant_module, "BLOCK", 20000)
    py, cc = _both(lambda: DSAController(DESIGN), tr2(t0_s=0.0), 0.2, seed=4)
    assert py[0].completed
    _assert_same(py, cc)


def test_end_stop_agrees():
    def coarse_off(ctrl):  # u_c limited to 0 V: the carriage stays, the lens alone follows r
        ctrl.coef[fused.U_C_MAX] = 0.0

    ramp = Profile(lambda t: (0.1 * t, 0.1, 0.0))  # past the +-1 mm stroke after 10 ms, at 0.1 m/s
    py, cc = _both(lambda: DSAController(DESIGN), ramp, 0.05, tweak=coarse_off)
    assert py[0].reason is StopReason.END_STOP
    _assert_same(py, cc)


def test_lock_loss_agrees():
    ramp = Profile(lambda t: (0.6 * t, 0.6, 0.0))  # 0.6 m/s > the interferometer's 0.40 m/s
    py, cc = _both(lambda: DSAController(DESIGN), ramp, 0.05)
    assert py[0].reason is StopReason.LOCK_LOSS
    _assert_same(py, cc)


def test_force_saturation_agrees():
    push = Profile(lambda t: (0.0, 0.0, 1e3))  # coarse feedforward m_c r''/K_ac far beyond the limit
    limits = LoopLimits.from_rig(RIG, saturation_s=0.5e-3)
    py, cc = _both(lambda: BenchmarkController(DESIGN), push, 0.02, limits=limits)
    assert py[0].reason is StopReason.FORCE_SATURATION
    _assert_same(py, cc)


def test_non_finite_reference_agrees():
    bad = Profile(lambda t: (np.where(np.abs(t - 2e-3) < 1e-6, math.nan, 0.0), 0.0, 0.0))
    py, cc = _both(lambda: DSAController(DESIGN), bad, 0.01)
    assert py[0].reason is StopReason.NON_FINITE and py[0].ticks == 40 and "r=nan" in py[0].message
    _assert_same(py, cc)


def test_non_finite_command_agrees():
    def corrupt(ctrl):  # an infinite switching gain: 0 * inf = NaN in (23) at rest
        ctrl.coef[fused.K_SW1] = math.inf

    py, cc = _both(lambda: DSAController(DESIGN), tr1(), 0.01, tweak=corrupt)
    assert py[0].reason is StopReason.NON_FINITE and "non-finite command" in py[0].message
    _assert_same(py, cc)


def test_auto_runs_the_compiled_loop_only_where_it_is_exact(monkeypatch):
    calls = []
    real_run = fastloop.run
    monkeypatch.setattr(fastloop, "run", lambda *a, **k: calls.append(1) or real_run(*a, **k))

    def runs_compiled(plant, ctrl) -> bool:
        before = len(calls)
        run_loop(plant, ctrl, tr1(), 0.002, LIMITS)
        return len(calls) > before

    assert runs_compiled(Plant(RIG), DSAController(DESIGN))

    class NoisyPlant(Plant):  # a plant that changes the step must run in the Python loop
        def step(self, u_f, u_c):
            return super().step(u_f, u_c)

    assert not runs_compiled(NoisyPlant(RIG), DSAController(DESIGN))
    patched = Plant(RIG)
    inner_step = patched.step
    patched.step = lambda u_f, u_c: inner_step(u_f, u_c)  # an instance patch, likewise
    assert not runs_compiled(patched, DSAController(DESIGN))
    ctrl = DSAController(DESIGN)
    inner = ctrl.step
    ctrl.step = functools.wraps(inner)(lambda *a: inner(*a))  # a wrapped controller step, likewise
    assert not runs_compiled(Plant(RIG), ctrl)

    class MyController(DSAController):
        pass

    assert not runs_compiled(Plant(RIG), MyController(DESIGN))
    with pytest.raises(AttributeError):
        DSAController(DESIGN).coef = np.zeros(3)  # the arrays the step closes over stay its own
    with monkeypatch.context() as m:  # a method replaced on the class
        m.setattr(Plant, "true_positions", lambda self: (0.0, 0.0))
        assert not runs_compiled(Plant(RIG), DSAController(DESIGN))
    with pytest.raises(ValueError, match="engine='compiled' needs"):
        run_loop(NoisyPlant(RIG), DSAController(DESIGN), tr1(), 0.005, LIMITS, engine="compiled")
    with pytest.raises(ValueError, match="engine must be one of"):
        run_loop(Plant(RIG), DSAController(DESIGN), tr1(), 0.005, LIMITS, engine="fast")


def _progress_lines(make_controller, trajectory, duration_s, every_s, limits=LIMITS, tweak=None):
    lines = {}
    for engine in ("python", "compiled"):
        got = lines[engine] = []
        ctrl = make_controller()
        if tweak is not None:
            tweak(ctrl)
        run_loop(Plant(RIG, seed=1), ctrl, trajectory, duration_s, limits, x_c0=0.0, engine=engine,
                 progress=got.append, progress_every_s=every_s)
    return lines["python"], lines["compiled"]


@pytest.mark.parametrize("every_s", [0.003, 0.0123])  # 60 ticks (refills cut segments), 246 ticks
def test_progress_lines_are_the_python_loops(every_s):
    py, cc = _progress_lines(lambda: DSAController(DESIGN), tr1(), 0.03, every_s)
    assert py == cc and len(py) == int(0.03 / every_s)


def test_progress_lines_at_stops_are_the_python_loops():
    def coarse_off(ctrl):
        ctrl.coef[fused.U_C_MAX] = 0.0

    ramp = Profile(lambda t: (0.1 * t, 0.1, 0.0))
    for every_s in (0.0005, 0.001):  # the end stop falls on a progress tick or between two
        py, cc = _progress_lines(lambda: DSAController(DESIGN), ramp, 0.05, every_s, tweak=coarse_off)
        assert py == cc and py
    push = Profile(lambda t: (0.0, 0.0, 1e3))
    limits = LoopLimits.from_rig(RIG, saturation_s=0.5e-3)
    py, cc = _progress_lines(lambda: BenchmarkController(DESIGN), push, 0.02, 0.0005, limits=limits)
    assert py == cc
