"""The two control systems of the paper as 20 kHz controllers: Fig. 12(a) and Fig. 12(b).

Runtime interface (called by the loop once per tick n; the timing contract, dsa_mj/rig.py):

    ctrl = DSAController(make_design())
    ctrl.reset(x_f0)                             # at rest, x_f = x_c = x_f0 (m)
    u_f, u_c = ctrl.step(x_f, r, r_d, r_dd)      # y[n] and the reference at tick n -> u[n] (V)

x_f is the measured fine position at tick n (m); r, r_d, r_dd the reference and its exact first
and second derivatives at tick n (m, m/s, m/s^2).
After ``step``, plain float attributes hold the signals for recording: r_c, sigma, xhat_f, xhat_c,
xhatdot_c, u_ff (fine feedforward), u_pid, u_dec (decoupling), u_f, u_c; ``n`` counts the steps.

Composition of Fig. 12(a) (Sec. 4.4; Fig. 12 itself is not in the text):
* observer: the steady-state Kalman filter (Sec. 4.1) on y = x_f and the applied u_f, u_c (its
  model holds the command delay: u[n-1] and u[n-2] both act on the last tick);
* decoupling ("prefilter" K_af^-1 P_d^-1): u_f += -(k xhat_c + c xhatdot_c)/K_af, cancelling the
  coupling force of (2) (without it the fine coil would need ~160 V to hold 100 mm);
* fine feedforward K_af^-1 P_f^-1: u_f += (m_f r'' + c r' + k r)/K_af;
  the two together are (m_f r'' + P_d (r - xhat_c))/K_af, and the estimated relative coupling
  force P_d (r - xhat_c) passes a one-pole low-pass (DecouplingDesign.lpf_hz, 200 Hz): with the raw
  estimates the decoupling is a second, high-gain feedback path from x_f to u_f (the Kalman filter
  reads unexplained x_f motion as carriage motion) that raises the fine loop's peak |S| from 8.5 to
  13.6 dB (9.0 dB with the low-pass; with the command delay d = Ts/2, docs/design.md §11).
  Filtering the relative force (small, slow) rather than k xhat_c keeps the lag off k r;
* fine feedback: the tamed PID (12) on e = r - x_f;
* coarse reference, blend first and shape after: r_c = G_ffc((1 - alpha) r + alpha x_f).
  Read literally, r_c = (1 - alpha) G_ffc(r) + alpha x_f passes alpha x_f around G_ffc and leaves
  alpha times the sliding loop's velocity lag (~13 ms: ~2 mm of x_f - x_c at 0.33 m/s, beyond the
  +-1 mm stroke); blending first keeps x_f - x_c well inside the stroke, as Fig. 14(i)(j) shows;
* coarse feedback: the SMC (Sec. 4.3) on r_c and the Kalman estimates xhat_c, xhatdot_c.
Fig. 12(b), the benchmark: the same fine part; master-slave (alpha = 1, r_c = x_f, no G_ffc) and a
lead-lag on e_c = r_c - xhat_c, with the coarse feedforward m_c r''/K_ac added to u_c (Sec. 4.5).

Commands are limited to what the rig applies (fine amplifier +-u_f_max; coarse +-u_c_max, the
smaller of the servo input range and F_max/K_ac), and the Kalman filter is fed the limited values.
A non-finite measurement or reference raises ValueError (the hardware supervisor relies on it);
no non-finite command is ever returned.

Speed: the difference equations of the blocks in :mod:`dsa_mj.control` (kalman, pid, shaping,
smc, leadlag) are fused into one compiled step, :mod:`dsa_mj.control.fused`, which the compiled
loops (dsa_mj/loop/compiled.py, the rig's) call too through ``controller_kernel()``
(dsa_mj/control/kernel.py); these classes wrap it for per-tick use.
:mod:`dsa_mj.control.reference` composes the same blocks readably; tests check that both agree tick
by tick.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from dsa_mj.control import fused
from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.control.fused import CtrlState
from dsa_mj.control.kernel import ControllerKernel

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    import numpy as np

    from dsa_mj.design import Design


def _check_x0(x_f0: float) -> float:
    x_f0 = float(x_f0)
    if not math.isfinite(x_f0):
        raise ValueError(f"reset: x_f0 must be finite, got {x_f0!r}")
    return x_f0


def _slot(slot: CtrlState, doc: str) -> property:
    """A read-only float attribute: the state's slot after the last step (a plain-int index: see
    dsa_mj.kernels.slots on IntEnum look-ups in per-tick code)."""
    i = int(slot)
    return property(lambda self: self._state.item(i), doc=doc)


class FusedController:
    """Common interface: ``reset(x_f0)``, ``step(x_f, r, r_d, r_dd) -> (u_f, u_c)``, recorded floats.

    ``coef`` (the folded design, layout :class:`~dsa_mj.control.fused.CtrlCoef`) and ``state``
    (layout :class:`~dsa_mj.control.fused.CtrlState`) are what the compiled loop runs on
    (:meth:`kernel_arrays`); the attributes below read the state after the last step.

    Compiled-loop contract: the compiled loops run the kernel of :meth:`controller_kernel`
    (:func:`dsa_mj.control.fused.step` on :meth:`kernel_arrays`) in place of the members in
    :data:`COMPILED_LOOP_BYPASSES`. A subclass that changes any of them must also define
    ``kernel_arrays`` or ``controller_kernel`` (None: run on the Python engine; or a kernel of its
    own, docs/compiled-controller.md); defining one without either raises TypeError. ``step``
    cannot be replaced on an instance (it is a read-only attribute); wrap the controller instead.
    """

    #: what the compiled loop does not call or read: it works on the coefficient and state arrays
    COMPILED_LOOP_BYPASSES = ("step", "r_c", "sigma", "xhat_c")

    _sliding_mode: bool

    def __init_subclass__(cls, **kwargs) -> None:
        """A subclass that changes a bypassed member must declare ``kernel_arrays`` itself."""
        super().__init_subclass__(**kwargs)
        changed = [name for name in FusedController.COMPILED_LOOP_BYPASSES if name in vars(cls)]
        if changed and not {"kernel_arrays", "controller_kernel"} & set(vars(cls)):
            raise TypeError(f"{cls.__name__} overrides {', '.join(changed)}, "
                            "which the compiled loop bypasses: define kernel_arrays() or "
                            "controller_kernel() too (return None to run on the Python engine)")

    def __init__(self, design: Design):
        self.design = design
        self._coef = fused.coefficients(design, self._sliding_mode)
        self._state = fused.initial_state(self._coef, 0.0)
        coef, state, kernel, n_steps = self._coef, self._state, fused.step, int(CtrlState.N_STEPS)

        def step(x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
            status, u_f, u_c = kernel(coef, state, x_f, r, r_d, r_dd)
            if status:
                n = int(state[n_steps])
                if status == fused.CtrlStatus.BAD_INPUT:
                    raise non_finite_input(n, x_f, r, r_d, r_dd)
                raise non_finite_command(n, u_f, u_c)
            return u_f, u_c

        self._step = step

    step = property(lambda self: self._step, doc="""``step(x_f, r, r_d, r_dd) -> (u_f, u_c)``: tick n.

    Measured x_f (m), reference r, r', r'' (m, m/s, m/s^2) -> the command in V, held over the next
    tick. Raises ValueError for a non-finite input (nothing changes) or command. (A closure over the
    arrays: no attribute look-ups per call.)""")
    coef = property(lambda self: self._coef, doc="the folded design (layout fused.CtrlCoef)")
    state = property(lambda self: self._state, doc="the state after the last step (layout fused.CtrlState)")

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(coef, state): the controller's declaration that the compiled loop may run
        :func:`dsa_mj.control.fused.step` on them in place of :data:`COMPILED_LOOP_BYPASSES`."""
        return self._coef, self._state

    def controller_kernel(self) -> ControllerKernel | None:
        """The compiled interface (dsa_mj/control/kernel.py): :func:`dsa_mj.control.fused.step` on
        (coef, state), r_c, xhat_c and sigma from the state; None when :meth:`kernel_arrays` is."""
        arrays = self.kernel_arrays()
        if arrays is None:
            return None
        coef, state = arrays
        return ControllerKernel(fused.step, coef, state, slot_r_c=int(CtrlState.R_C),
                                slot_xhat_c=int(CtrlState.KF_XC), slot_sigma=int(CtrlState.SIGMA),
                                slot_u_f_applied=int(CtrlState.U_F_PREV),
                                slot_u_c_applied=int(CtrlState.U_C_PREV))

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m): every state consistent, commands zero."""
        self._state[:] = fused.initial_state(self._coef, _check_x0(x_f0))

    # the signals of the last step (SI units), read from the state
    n = property(lambda self: int(self._state[CtrlState.N_STEPS]), doc="steps since reset")
    r_c = _slot(CtrlState.R_C, "coarse reference r_c, m")
    sigma = _slot(CtrlState.SIGMA, "sliding variable (19)")
    xhat_f = property(lambda self: self._state.item(_KF_D) + self._state.item(_KF_XC), doc="Kalman x_f, m")
    xhat_c = _slot(CtrlState.KF_XC, "Kalman x_c, m")
    xhatdot_c = _slot(CtrlState.KF_VC, "Kalman xdot_c, m/s")
    u_ff = _slot(CtrlState.U_FF, "fine feedforward, V")
    u_pid = _slot(CtrlState.U_PID, "tamed PID output, V")
    u_dec = _slot(CtrlState.U_DEC, "decoupling, V")
    u_f = _slot(CtrlState.U_F_PREV, "fine command applied, V")
    u_c = _slot(CtrlState.U_C_PREV, "coarse command applied, V")


_KF_D, _KF_XC = int(CtrlState.KF_D), int(CtrlState.KF_XC)


class DSAController(FusedController):
    """Fig. 12(a): tamed PID + feedforward + decoupling on the fine actuator, SMC on the coarse one.

    ``step(x_f, r, r_d, r_dd)``: measured x_f (m), reference r, r', r'' (m, m/s, m/s^2) at tick n
    -> (u_f, u_c) in V, held over the next tick. See the module docstring for the composition.
    """

    _sliding_mode = True


class BenchmarkController(FusedController):
    """Fig. 12(b): the same fine part; master-slave lead-lag with feedforward on the coarse actuator.

    ``step(x_f, r, r_d, r_dd)`` as :class:`DSAController`; ``sigma`` stays 0 (no sliding surface).
    """

    _sliding_mode = False
