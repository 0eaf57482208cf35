"""The two control systems of the paper as 20 kHz controllers: Fig. 12(a) and Fig. 12(b).

Runtime interface (called by the loop once per tick n; timing contract of dsa_mj/rig.py):

    ctrl = DSAController(make_design())
    ctrl.reset(x_f0)                             # at rest, x_f = x_c = x_f0 (m)
    u_f, u_c = ctrl.step(x_f, r, r_d, r_dd)      # y[n] and the reference at tick n -> u[n] (V)

x_f is the measured fine position at tick n (m); r, r_d, r_dd the reference and its exact first
and second derivatives at tick n (m, m/s, m/s^2). u[n] is held over [n Ts, (n+1) Ts).
After ``step``, plain float attributes hold the signals for recording: r_c, sigma, xhat_f, xhat_c,
xhatdot_c, u_ff (fine feedforward), u_pid, u_dec (decoupling), u_f, u_c; ``n`` counts the steps.

Composition of Fig. 12(a) (Sec. 4.4; Fig. 12 itself is not in the text):
* observer: the steady-state Kalman filter (Sec. 4.1) on y = x_f and the applied u_f, u_c;
* decoupling ("prefilter" K_af^-1 P_d^-1): u_f += -(k xhat_c + c xhatdot_c)/K_af, cancelling the
  coupling force of (2) (without it the fine coil would need ~160 V to hold 100 mm);
* fine feedforward K_af^-1 P_f^-1: u_f += (m_f r'' + c r' + k r)/K_af;
  the two together are (m_f r'' + P_d (r - xhat_c))/K_af, and the estimated relative coupling
  force P_d (r - xhat_c) passes a one-pole low-pass (DecouplingDesign.lpf_hz, 200 Hz): with the raw
  estimates the decoupling is a second, high-gain feedback path from x_f to u_f (the Kalman filter
  reads unexplained x_f motion as carriage motion) that raises the fine loop's peak |S| from 5.8 to
  10.1 dB (6.2 dB with the low-pass). Filtering the relative force (small, slow) rather than
  k xhat_c keeps the lag off k r;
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
closed loop (dsa_mj/fastloop.py) calls too; these classes wrap it for per-tick use.
:mod:`dsa_mj.control.reference` composes the same blocks readably; tests check that both agree tick
by tick.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from dsa_mj.control import fused
from dsa_mj.control.fused import (
    BAD_INPUT,
    N_STEPS,
    R_C,
    SIGMA,
    U_C_PREV,
    U_DEC,
    U_F_PREV,
    U_FF,
    U_PID,
    VC,
    XC,
    D,
)

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import Design


def _bad_input(n: int, x_f: float, r: float, r_d: float, r_dd: float) -> ValueError:
    bad = [f"{k}={v!r}" for k, v in (("x_f", x_f), ("r", r), ("r_d", r_d), ("r_dd", r_dd))
           if not math.isfinite(v)]
    return ValueError(f"controller input at step {n} is not finite: {', '.join(bad)}")


def _bad_output(n: int, u_f: float, u_c: float) -> ValueError:
    return ValueError(f"controller produced a non-finite command at step {n} (u_f={u_f!r}, u_c={u_c!r}); "
                      "its state is corrupt: reset() it")


def _check_x0(x_f0: float) -> float:
    x_f0 = float(x_f0)
    if not math.isfinite(x_f0):
        raise ValueError(f"reset: x_f0 must be finite, got {x_f0!r}")
    return x_f0


class FusedController:
    """Common interface: ``reset(x_f0)``, ``step(x_f, r, r_d, r_dd) -> (u_f, u_c)``, recorded floats.

    ``coef`` (the folded design) and ``state`` (float arrays, slots of dsa_mj.control.fused) are
    what the compiled loop runs on; the attributes below read the state after the last step.
    """

    _sliding_mode: bool

    def __init__(self, design: Design):
        self.design = design
        self._coef = fused.coefficients(design, self._sliding_mode)
        self._state = fused.initial_state(self._coef, 0.0)
        coef, state, kernel = self._coef, self._state, fused.step

        def step(x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
            status, u_f, u_c = kernel(coef, state, x_f, r, r_d, r_dd)
            if status:
                n = int(state[N_STEPS])
                raise _bad_input(n, x_f, r, r_d, r_dd) if status == BAD_INPUT else _bad_output(n, u_f, u_c)
            return u_f, u_c

        self._fused_step = step
        self.step = step  # instance attribute: no method binding per tick

    coef = property(lambda self: self._coef, doc="the folded design (slots of dsa_mj.control.fused)")
    state = property(lambda self: self._state, doc="the state after the last step (fused's slots)")

    def runs_fused_step(self) -> bool:
        """``step`` is still the kernel wrapper made here (the compiled loop may then run the kernel)."""
        return self.step is self._fused_step

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m): every state consistent, commands zero."""
        self.state[:] = fused.initial_state(self.coef, _check_x0(x_f0))

    # the signals of the last step (SI units), read from the state
    n = property(lambda self: int(self.state[N_STEPS]), doc="steps since reset")
    r_c = property(lambda self: self.state.item(R_C), doc="coarse reference r_c, m")
    sigma = property(lambda self: self.state.item(SIGMA), doc="sliding variable (19)")
    xhat_f = property(lambda self: self.state.item(D) + self.state.item(XC), doc="Kalman x_f, m")
    xhat_c = property(lambda self: self.state.item(XC), doc="Kalman x_c, m")
    xhatdot_c = property(lambda self: self.state.item(VC), doc="Kalman xdot_c, m/s")
    u_ff = property(lambda self: self.state.item(U_FF), doc="fine feedforward, V")
    u_pid = property(lambda self: self.state.item(U_PID), doc="tamed PID output, V")
    u_dec = property(lambda self: self.state.item(U_DEC), doc="decoupling, V")
    u_f = property(lambda self: self.state.item(U_F_PREV), doc="fine command applied, V")
    u_c = property(lambda self: self.state.item(U_C_PREV), doc="coarse command applied, V")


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
