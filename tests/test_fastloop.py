"""The compiled engine (dsa_mj/loop/compiled.py) against the Python engine: the same run, tick for tick.

Both loops call the same plant and controller kernels, so everything must agree exactly: every
signal of every tick, the stop reason, its message and the tick it names, for each way a run ends.
The plant's per-block arrays are shortened so that the refills inside a run are crossed too.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import numpy as np
import pytest

import dsa_mj.sim.plant as plant_module
from dsa_mj.control import fused
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.control.fused import CtrlCoef
from dsa_mj.control.kernel import STEP_TYPE
from dsa_mj.design import make_design
from dsa_mj.loop import SIGNALS, LoopLimits, StopReason, compiled, run_loop, signals
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import tr1, tr2

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
DESIGN = make_design(params=RIG)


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


def test_a_run_that_ends_on_a_refill_agrees():
    py, cc = _both(lambda: DSAController(DESIGN), tr1(t0_s=0.0), 3 * 97 / RIG.fs_hz)  # 3 blocks exactly
    assert py[0].completed and py[0].ticks == 3 * 97
    _assert_same(py, cc)


def test_end_stop_agrees():
    def coarse_off(ctrl):  # u_c limited to 0 V: the carriage stays, the lens alone follows r
        ctrl.coef[CtrlCoef.U_C_MAX] = 0.0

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
        ctrl.coef[CtrlCoef.SMC_K_SW1] = math.inf

    py, cc = _both(lambda: DSAController(DESIGN), tr1(), 0.01, tweak=corrupt)
    assert py[0].reason is StopReason.NON_FINITE and "non-finite command" in py[0].message
    _assert_same(py, cc)


def _runs_compiled(monkeypatch, plant, ctrl, **kw) -> bool:
    calls = []
    real_run = compiled.run
    with monkeypatch.context() as m:
        m.setattr(compiled, "run", lambda *a, **k: calls.append(1) or real_run(*a, **k))
        run_loop(plant, ctrl, tr1(), 0.002, LIMITS, **kw)
    return bool(calls)


class OwnStepPlant(Plant):
    """A plant that changes the step (here: only counts) and declares that it has no compiled kernel."""

    steps = 0

    def step(self, u_f, u_c):
        self.steps += 1
        return super().step(u_f, u_c)

    def kernel_arrays(self):
        return None


def test_auto_runs_compiled_where_plant_and_controller_declare_their_kernels(monkeypatch):
    assert _runs_compiled(monkeypatch, Plant(RIG), DSAController(DESIGN))
    assert _runs_compiled(monkeypatch, Plant(RIG), BenchmarkController(DESIGN))

    class MyController(DSAController):  # the same kernel, declared by inheritance
        pass

    assert _runs_compiled(monkeypatch, Plant(RIG), MyController(DESIGN))
    with pytest.raises(ValueError, match="engine must be one of"):
        run_loop(Plant(RIG), DSAController(DESIGN), tr1(), 0.005, LIMITS, engine="fast")


def test_a_plant_that_declares_no_kernel_runs_on_the_python_engine(monkeypatch):
    plant = OwnStepPlant(RIG)
    assert not _runs_compiled(monkeypatch, plant, DSAController(DESIGN))
    assert plant.steps == round(0.002 * RIG.fs_hz)  # its own step ran every tick
    with pytest.raises(ValueError, match=re.escape("engine='compiled' cannot run this loop: "
                                                   "OwnStepPlant.kernel_arrays() is None")):
        run_loop(OwnStepPlant(RIG), DSAController(DESIGN), tr1(), 0.005, LIMITS, engine="compiled")


def test_a_controller_that_declares_no_kernel_runs_on_the_python_engine(monkeypatch):
    class Offset(DSAController):  # a changed step, declared
        def step(self, x_f, r, r_d, r_dd):
            return super().step(x_f, r + 1e-9, r_d, r_dd)

        def kernel_arrays(self):
            return None

    assert not _runs_compiled(monkeypatch, Plant(RIG), Offset(DESIGN))
    with pytest.raises(ValueError, match=re.escape("Offset.controller_kernel() is None")):
        run_loop(Plant(RIG), Offset(DESIGN), tr1(), 0.005, LIMITS, engine="compiled")


def test_an_undeclared_override_of_what_the_compiled_loop_bypasses_is_refused():
    for base, name in [(Plant, "step"), (Plant, "measurement"), (Plant, "true_positions"),
                       (DSAController, "step"), (DSAController, "r_c")]:
        with pytest.raises(TypeError, match=f"overrides {name}, which the compiled loop bypasses"):
            type("Changed", (base,), {name: lambda self, *a: None})
    ctrl = DSAController(DESIGN)
    with pytest.raises(AttributeError):
        ctrl.step = functools.wraps(ctrl.step)(lambda *a: (0.0, 0.0))  # not on an instance either
    with pytest.raises(AttributeError):
        DSAController(DESIGN).coef = np.zeros(3)  # the arrays the step closes over stay its own


@pytest.mark.parametrize(("make", "why"), [
    (lambda: dict(supervisor=object()), "a supervisor filters every command"),
    (lambda: dict(recorder=[]), "the recorder takes rows one tick at a time"),
])
def test_compiled_says_why_not(make, why):
    with pytest.raises(ValueError, match=why):
        run_loop(Plant(RIG), DSAController(DESIGN), tr1(), 0.005, LIMITS, engine="compiled", **make())


def test_compiled_refuses_rigs_and_controllers_without_its_kernels():
    from dsa_mj.control.reference import ReferenceDSAController
    from hw.safety import SupervisedRig

    for rig, ctrl, why in [
            (SupervisedRig(Plant(RIG)), DSAController(DESIGN), "the rig (SupervisedRig) is not"),
            (Plant(RIG), ReferenceDSAController(DESIGN), "the controller (ReferenceDSAController) is not")]:
        with pytest.raises(ValueError, match=re.escape(why)):
            run_loop(rig, ctrl, tr1(), 0.005, LIMITS, engine="compiled")


def test_both_engines_word_their_stops_with_the_one_writer(monkeypatch):
    """Replace the writer: every stop message of both engines changes with it."""
    def writer(reason, tick, detail="", **kw):
        return f"<{reason.name} {tick}>"

    monkeypatch.setattr(signals, "stop_message", writer)
    ramp = Profile(lambda t: (0.6 * t, 0.6, 0.0))  # lock loss
    py, cc = _both(lambda: DSAController(DESIGN), ramp, 0.05)
    assert py[0].message == cc[0].message == f"<LOCK_LOSS {py[0].ticks}>"
    push = Profile(lambda t: (0.0, 0.0, 1e3))
    py, cc = _both(lambda: BenchmarkController(DESIGN), push, 0.02, limits=LoopLimits.from_rig(RIG, 0.5e-3))
    assert py[0].message == cc[0].message == f"<FORCE_SATURATION {py[0].ticks - 1}>"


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
        ctrl.coef[CtrlCoef.U_C_MAX] = 0.0

    ramp = Profile(lambda t: (0.1 * t, 0.1, 0.0))
    for every_s in (0.0005, 0.001):  # the end stop falls on a progress tick or between two
        py, cc = _progress_lines(lambda: DSAController(DESIGN), ramp, 0.05, every_s, tweak=coarse_off)
        assert py == cc and py
    push = Profile(lambda t: (0.0, 0.0, 1e3))
    limits = LoopLimits.from_rig(RIG, saturation_s=0.5e-3)
    py, cc = _progress_lines(lambda: BenchmarkController(DESIGN), push, 0.02, 0.0005, limits=limits)
    assert py == cc


def _bar_lines(make_controller, trajectory, duration_s, every_s, engine, tweak=None):
    """The plain lines a Progress on a pipe prints when the loop drives it (dsa-mj run on a pipe)."""
    import io

    from dsa_mj.runtime.progress import Progress

    out = io.StringIO()
    ctrl = make_controller()
    if tweak is not None:
        tweak(ctrl)
    with Progress(duration_s, "s", name="x", file=out, tty=False) as bar:
        run_loop(Plant(RIG, seed=1), ctrl, trajectory, duration_s, LIMITS, x_c0=0.0, engine=engine,
                 progress=bar, progress_every_s=every_s)
    return out.getvalue().splitlines()


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_a_progress_bar_on_a_pipe_prints_the_loops_own_lines(engine):
    """Driven by either engine, a Progress on a pipe prints exactly the lines the callable gets
    ("[name] t = ... / ... s"), also when the run stops at the end stop between two of them."""
    py, _ = _progress_lines(lambda: DSAController(DESIGN), tr1(), 0.03, 0.003)
    got = _bar_lines(lambda: DSAController(DESIGN), tr1(), 0.03, 0.003, engine)
    assert got == [f"[x] {line}" for line in py] and len(py) == 10

    def coarse_off(ctrl):
        ctrl.coef[CtrlCoef.U_C_MAX] = 0.0

    ramp = Profile(lambda t: (0.1 * t, 0.1, 0.0))
    py, _ = _progress_lines(lambda: DSAController(DESIGN), ramp, 0.05, 0.001, tweak=coarse_off)
    got = _bar_lines(lambda: DSAController(DESIGN), ramp, 0.05, 0.001, engine, tweak=coarse_off)
    assert got == [f"[x] {line}" for line in py] and py


def test_one_compilation_of_the_loop_serves_every_controller():
    """run_segment is compiled for explicit signatures only: the controller's step a first-class
    function, so the paper's two controllers (and any other) share one compilation."""
    for controller in (DSAController, BenchmarkController):
        run_loop(Plant(RIG), controller(DESIGN), tr1(), 0.001, LIMITS, engine="compiled")
    assert len(compiled.run_segment.signatures) == 1
    assert compiled.run_segment.signatures[0][0] == STEP_TYPE
    with pytest.raises(TypeError, match="No matching definition"):  # never a specialisation on one step
        compiled.run_segment(fused.step, *([None] * 18))
