"""A user's compiled controller (examples/compiled_controller.py) in both engines, and bad kernels refused.

The example runs in the compiled loop and the Python engine bit for bit, tracks a 1 mm move, and
agrees with the paper's Fig. 12(b) (BenchmarkController: the same blocks fused in other coordinates,
an independent path) to rounding. A kernel the compiled loops could not call is refused in one line.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from numba import njit, types

import dsa_mj.sim.plant as plant_module
from dsa_mj.control.dsa import BenchmarkController
from dsa_mj.control.kernel import STEP_SIGNATURE, ControllerKernel
from dsa_mj.design import make_design
from dsa_mj.loop import SIGNALS, LoopLimits, StopReason, compiled, run_loop
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import minimum_jerk
from examples import compiled_controller as example

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
DESIGN = make_design(params=RIG)
MOVE = minimum_jerk(distance_m=1e-3, duration_s=0.02, t0_s=0.002)  # 1 mm in 20 ms


def _run(make, engine, trajectory=MOVE, duration_s=0.03, seed=3):
    plant, ctrl = Plant(RIG, seed=seed), make()
    return run_loop(plant, ctrl, trajectory, duration_s, LIMITS, x_c0=0.0, engine=engine), plant, ctrl


def _assert_same(a, b):
    (ra, pa, ca), (rb, pb, cb) = a, b
    assert (ra.reason, ra.message, ra.ticks) == (rb.reason, rb.message, rb.ticks)
    for name in SIGNALS:
        np.testing.assert_array_equal(ra[name], rb[name], err_msg=name)
    assert list(ra.controller_signals) == list(rb.controller_signals) == ["u_pid", "u_ff"]
    assert ra.controller_units == rb.controller_units == {"u_pid": "V", "u_ff": "V"}
    for name in ra.controller_signals:
        np.testing.assert_array_equal(ra.controller_signals[name], rb.controller_signals[name], err_msg=name)
    np.testing.assert_array_equal(ca.state, cb.state)
    np.testing.assert_array_equal(pa.data.qpos, pb.data.qpos)


def test_the_example_runs_compiled_and_in_python_bit_for_bit(monkeypatch):
    monkeypatch.setattr(plant_module, "BLOCK", 97)  # the plant refills inside the run too
    calls = []
    real = compiled.run
    monkeypatch.setattr(compiled, "run", lambda *a, **k: calls.append(1) or real(*a, **k))
    cc = _run(lambda: example.make(DESIGN), "auto")
    assert calls, "auto did not choose the compiled engine"
    py = _run(lambda: example.make(DESIGN), "python")
    assert py[0].completed
    _assert_same(py, cc)
    assert np.isnan(cc[0]["sigma"]).all()  # NO_SLOT: NaN in the record (and the Python sigma is NaN)


def test_the_example_tracks_a_move_as_the_papers_benchmark_does():
    res, _, _ = _run(lambda: example.make(DESIGN), "compiled")
    ref, _, _ = _run(lambda: BenchmarkController(DESIGN), "compiled")
    assert res.completed and np.ptp(res["r"]) == pytest.approx(1e-3)
    assert np.abs(res["e"]).max() < 0.2e-6  # within 0.2 um during a 1 mm move in 20 ms
    assert np.abs(res["rel"]).max() < 0.5 * RIG.fine.stroke_m  # the carriage followed
    # Fig. 12(b) (the same blocks, Kalman in relative coordinates): equal up to rounding in the
    # commands, which the DACs' quantisation absorbs
    for name in ("u_f", "u_c"):
        np.testing.assert_allclose(res[name], ref[name], rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(res["x_f"], ref["x_f"], rtol=0, atol=1e-12)
    own = res.controller_signals
    inside = np.abs(res["u_f"]) < DESIGN.u_f_max
    assert inside.all()
    np.testing.assert_allclose(own["u_pid"] + own["u_ff"], res["u_f"], rtol=0, atol=1e-12)


def test_the_examples_stops_agree_between_engines():
    bad = minimum_jerk(distance_m=1e-3, duration_s=0.02, t0_s=0.002)

    class NaNAt:  # r = NaN at one tick
        def evaluate(self, t):
            r, r_d, r_dd = bad.evaluate(t)
            r = np.where(np.abs(t - 3e-3) < 1e-6, math.nan, r)
            return r, r_d, r_dd

    py = _run(lambda: example.make(DESIGN), "python", NaNAt(), 0.01)
    cc = _run(lambda: example.make(DESIGN), "compiled", NaNAt(), 0.01)
    assert py[0].reason is StopReason.NON_FINITE and py[0].ticks == 60 and "r=nan" in py[0].message
    _assert_same(py, cc)

    def corrupt():  # a NaN gain: a NaN command at the first step
        ctrl = example.make(DESIGN)
        ctrl.coef[example.Coef.FF_M] = math.nan
        return ctrl

    py, cc = _run(corrupt, "python", duration_s=0.01), _run(corrupt, "compiled", duration_s=0.01)
    assert py[0].reason is StopReason.NON_FINITE and "non-finite command at step 1" in py[0].message
    _assert_same(py, cc)


def test_the_example_refuses_bad_parameters_and_input():
    with pytest.raises(ValueError, match="coarse_gain must be a positive number"):
        example.make(DESIGN, coarse_gain=-1.0)
    with pytest.raises(TypeError):
        example.make(DESIGN, coarse_hz=3.0)
    with pytest.raises(ValueError, match="x_f0 must be finite"):
        example.make(DESIGN).reset(math.nan)


@njit
def _lazy(c, s, x_f, r, r_d, r_dd):
    return 0, 0.0, 0.0


@njit(types.Tuple((types.int64, types.float64, types.float64))(
    types.float64[:], types.float64[:], types.float64, types.float64, types.float64, types.float64))
def _any_layout(c, s, x_f, r, r_d, r_dd):
    return 0, 0.0, 0.0


@njit(STEP_SIGNATURE)
def _good(c, s, x_f, r, r_d, r_dd):
    return 0, 0.0, 0.0


@pytest.mark.parametrize(("kwargs", "error", "why"), [
    (dict(step=lambda *a: (0, 0.0, 0.0)), TypeError, "is not a numba function"),
    (dict(step=_lazy), TypeError, "(_lazy) is not compiled for STEP_SIGNATURE"),
    (dict(step=_any_layout), TypeError, "(_any_layout) is not compiled for STEP_SIGNATURE"),
    (dict(coef=np.zeros(8)[::2]), TypeError, "coef must be a 1-D C-contiguous float64 array, got float64 1-D "
                                             "non-contiguous"),
    (dict(state=np.zeros(4, dtype=np.float32)), TypeError, "state must be a 1-D C-contiguous float64 array"),
    (dict(coef=[0.0, 1.0]), TypeError, "coef must be a 1-D C-contiguous float64 array, got list"),
    (dict(slot_r_c=4), ValueError, "slot_r_c = 4 is not a slot of the state (0..3) or NO_SLOT"),
    (dict(extra_signals=(("u", "V", 9),)), ValueError, "extra_signals['u'] = 9 is not a slot"),
    (dict(extra_signals=(("u", "V"),)), ValueError, "is not (name, unit, state slot)"),
    (dict(extra_signals=(("u", "V", 0), ("u", "m", 1))), ValueError, "repeats a name"),
])
def test_a_bad_kernel_is_refused_in_one_line(kwargs, error, why):
    args = dict(step=_good, coef=np.zeros(3), state=np.zeros(4)) | kwargs
    with pytest.raises(error, match=re.escape(why)) as e:
        ControllerKernel(**args)
    assert "\n" not in str(e.value)


def test_a_bad_kernel_stops_run_loop_before_the_run():
    class Bad(example.MasterSlave):
        def controller_kernel(self):
            return ControllerKernel(_lazy, self.coef, self.state)

    with pytest.raises(TypeError, match=re.escape("ControllerKernel.step (_lazy) is not compiled")):
        run_loop(Plant(RIG), Bad(DESIGN), MOVE, 0.002, LIMITS)


def test_the_loop_and_the_example_load_from_the_cache_in_a_new_process():
    """After this process compiled (or loaded) them, a fresh one compiles nothing: numba's cache serves
    the compiled loop (one signature for every controller) and the example's step."""
    _run(lambda: example.make(DESIGN), "compiled", duration_s=0.001)
    code = ("import dsa_mj.loop.compiled as c, examples.compiled_controller as e\n"
            "from dsa_mj.params import RigParams\nfrom dsa_mj.sim.plant import Plant\n"
            "c.compile_for(Plant(RigParams.default()).kernel_arrays())\n"
            "print(sum(c.run_segment.stats.cache_misses.values()), sum(e.step.stats.cache_misses.values()),"
            " sum(c.run_segment.stats.cache_hits.values()), sum(e.step.stats.cache_hits.values()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         timeout=300)
    assert out.stdout.split() == ["0", "0", "1", "1"]


def test_a_changed_step_or_a_forwarding_wrapper_runs_on_the_python_engine():
    class Offset(example.MasterSlave):  # a changed step, its kernel not declared again
        def step(self, x_f, r, r_d, r_dd):
            return super().step(x_f, r + 1e-9, r_d, r_dd)

    class Wrapper:  # forwards everything, controller_kernel included, to the real controller
        def __init__(self, inner):
            self.inner, self.steps = inner, 0

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def step(self, *a):
            self.steps += 1
            return self.inner.step(*a)

    why = "Offset overrides step below MasterSlave, which declares the kernel: define controller_kernel()"
    with pytest.raises(ValueError, match=re.escape(why)):
        run_loop(Plant(RIG), Offset(DESIGN), MOVE, 0.002, LIMITS, engine="compiled")
    res = run_loop(Plant(RIG), Offset(DESIGN), MOVE, 0.002, LIMITS)  # auto: the Python engine, its step
    assert res.completed and res["e"][0] == 0.0
    assert res.controller_signals == {}  # a kernel the loops refuse declares nothing: recorded_signals only
    wrapper = Wrapper(example.make(DESIGN))
    with pytest.raises(ValueError, match=re.escape("the controller (Wrapper) is not compiled")):
        run_loop(Plant(RIG), wrapper, MOVE, 0.002, LIMITS, engine="compiled")
    res = run_loop(Plant(RIG), wrapper, MOVE, 0.002, LIMITS)
    assert wrapper.steps == res.ticks == 40 and res.controller_signals == {}
