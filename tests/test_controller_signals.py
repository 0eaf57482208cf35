"""Signals a controller declares of its own (dsa_mj.loop.signals.ControllerSignals), in both engines.

A Python controller names float attributes (``recorded_signals``); a compiled one names state slots
(``ControllerKernel.extra_signals``). They come back in ``LoopResult.controller_signals`` with their
units, tick for tick, bit-identical between the engines, and are checked against the identity the
controller's own sums obey.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.control.fused import CtrlCoef, CtrlState
from dsa_mj.control.pid import TamedPID
from dsa_mj.design import make_design
from dsa_mj.loop import LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import minimum_jerk, tr1

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)
DESIGN = make_design(params=RIG)
MOVE = minimum_jerk(distance_m=20e-6, duration_s=0.01, t0_s=0.002, start_m=0.0)


class FineOnly:
    """The README's fine-only controller, with its two parts recorded."""

    recorded_signals = (("u_pid", "V"), ("u_ff", "V"))

    def __init__(self, design):
        self.pid, self.k_over_K_af = TamedPID(design.pid), design.model.k / design.model.K_af
        self.r_c = self.sigma = self.xhat_c = 0.0
        self.u_pid = self.u_ff = math.nan

    def reset(self, x_f0=0.0):
        self.pid.reset()
        self.x_c = x_f0

    def step(self, x_f, r, r_d, r_dd):
        self.u_pid = self.pid.step(r - x_f)
        self.u_ff = self.k_over_K_af * (r - self.x_c)
        return self.u_pid + self.u_ff, 0.0


class WithParts(DSAController):
    """The paper's controller, declaring three of its state slots as extra signals."""

    def controller_kernel(self):
        k = super().controller_kernel()
        return dataclasses.replace(k, extra_signals=(("u_ff", "V", int(CtrlState.U_FF)),
                                                     ("u_pid", "V", int(CtrlState.U_PID)),
                                                     ("u_dec", "V", int(CtrlState.U_DEC))))


def test_a_python_controllers_recorded_signals_come_back_with_their_units():
    res = run_loop(Plant(RIG, seed=1), FineOnly(DESIGN), MOVE, 0.015, LIMITS, x_c0=0.0)
    assert res.completed
    own = res.controller_signals
    assert list(own) == ["u_pid", "u_ff"] and res.controller_units == {"u_pid": "V", "u_ff": "V"}
    assert all(len(v) == res.ticks for v in own.values())
    np.testing.assert_array_equal(own["u_pid"] + own["u_ff"], res["u_f"])  # the command is their sum
    np.testing.assert_array_equal(own["u_ff"], DESIGN.model.k / DESIGN.model.K_af * res["r"])  # x_c = 0


def _both(make, trajectory, duration_s, limits=LIMITS, tweak=None):
    out = []
    for engine in ("python", "compiled"):
        ctrl = make()
        if tweak is not None:
            tweak(ctrl)
        out.append(run_loop(Plant(RIG, seed=2), ctrl, trajectory, duration_s, limits, x_c0=0.0,
                            engine=engine))
    return out


def test_a_compiled_controllers_extra_signals_agree_between_engines():
    py, cc = _both(lambda: WithParts(DESIGN), tr1(t0_s=0.002), 0.03)
    assert py.completed and list(py.controller_signals) == ["u_ff", "u_pid", "u_dec"]
    assert py.controller_units == cc.controller_units == {"u_ff": "V", "u_pid": "V", "u_dec": "V"}
    for name in py.controller_signals:
        np.testing.assert_array_equal(py.controller_signals[name], cc.controller_signals[name], err_msg=name)
    own = py.controller_signals
    total = own["u_ff"] + own["u_pid"] + own["u_dec"]  # (4) + (12) + (6): the command before its limit
    inside = np.abs(py["u_f"]) < DESIGN.u_f_max
    assert inside.all()
    np.testing.assert_allclose(total, py["u_f"], rtol=0, atol=1e-12 * np.abs(own["u_ff"]).max())
    assert np.ptp(own["u_pid"]) > 0  # the feedback worked: not a trivial run


def test_extra_signals_stop_with_the_run():
    def corrupt(ctrl):  # an infinite switching gain: a NaN command once sigma leaves 0
        ctrl.coef[CtrlCoef.SMC_K_SW1] = math.inf

    py, cc = _both(lambda: WithParts(DESIGN), tr1(), 0.01, tweak=corrupt)
    assert py.reason is StopReason.NON_FINITE and py.message == cc.message and py.ticks == cc.ticks
    for name in py.controller_signals:
        assert len(cc.controller_signals[name]) == cc.ticks
        np.testing.assert_array_equal(py.controller_signals[name], cc.controller_signals[name])
    dash = minimum_jerk(distance_m=0.1, duration_s=0.01, t0_s=0.0, start_m=0.0)  # 19 m/s: beyond lock
    py, cc = _both(lambda: WithParts(DESIGN), dash, 0.02)
    assert py.reason is StopReason.LOCK_LOSS and py.ticks == cc.ticks > 0
    for name in py.controller_signals:
        assert len(py.controller_signals[name]) == py.ticks
        np.testing.assert_array_equal(py.controller_signals[name], cc.controller_signals[name])


def test_no_declared_signals_give_empty_dicts():
    res = run_loop(Plant(RIG), DSAController(DESIGN), tr1(), 0.002, LIMITS)
    assert res.controller_signals == {} and res.controller_units == {}


@pytest.mark.parametrize(("declared", "why"), [
    ((("u_f", "V"),), "'u_f' is one of the loop's own SIGNALS"),
    ((("a", "V"), ("a", "m")), "repeat a name"),
    ((("not a name", "V"),), "is not (identifier, unit)"),
    (("u_pid",), "must be ((name, unit), ...)"),
    ((("u_missing", "V"),), "'FineOnly' object has no attribute 'u_missing'"),
    ((("pid", "V"),), "pid is TamedPID, not a float"),
])
def test_bad_declarations_are_refused_in_one_line(declared, why):
    ctrl = FineOnly(DESIGN)
    ctrl.recorded_signals = declared
    with pytest.raises(ValueError, match=re.escape(why)) as e:
        run_loop(Plant(RIG), ctrl, tr1(), 0.002, LIMITS)
    assert "\n" not in str(e.value)


def test_declaring_in_both_places_is_refused():
    ctrl = WithParts(DESIGN)
    ctrl.recorded_signals = (("u_ff", "V"),)
    with pytest.raises(ValueError, match="declare its signals once, in the kernel's extra_signals"):
        run_loop(Plant(RIG), ctrl, tr1(), 0.002, LIMITS)
