"""Readable reference of the two control systems (Fig. 12(a), (b)), composed of the blocks.

:mod:`dsa_mj.control.dsa` runs the same difference equations fused into one function for speed;
tests/test_control.py checks that the two agree tick by tick. Use the fused classes in the loop.

Runtime interface (called by the loop once per tick n; the timing contract, dsa_mj/rig.py):

    ctrl = ReferenceDSAController(make_design())
    ctrl.reset(x_f0)                             # at rest, x_f = x_c = x_f0 (m)
    u_f, u_c = ctrl.step(x_f, r, r_d, r_dd)      # y[n] and the reference at tick n -> u[n] (V)

x_f is the measured fine position at tick n (m); r, r_d, r_dd the reference and its exact first
and second derivatives at tick n (m, m/s, m/s^2). The commands are limited to what the rig can
apply (fine amplifier +-u_f_max; coarse +-u_c_max, the smaller of the servo input range and
F_max/K_ac) and the Kalman filter is fed those limited commands.
After ``step`` plain float attributes hold the signals for recording: r_c, sigma, xhat_f, xhat_c,
xhatdot_c, u_ff (fine feedforward), u_pid, u_dec (decoupling), u_f, u_c.

A non-finite measurement or reference raises ValueError (the hardware supervisor relies on it);
the controller never returns a non-finite command.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.control.kalman import SteadyStateKalman
from dsa_mj.control.leadlag import LeadLag
from dsa_mj.control.pid import TamedPID
from dsa_mj.control.shaping import ShapingFilter
from dsa_mj.control.smc import SlidingModeController

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import Design


class _FinePart:
    """What both controllers share: Kalman filter, tamed PID, fine feedforward and decoupling."""

    def __init__(self, design: Design):
        self.design = design
        m = design.model
        self.kalman = SteadyStateKalman(design.kalman)
        self.pid = TamedPID(design.pid)
        self._k_af = m.K_af
        self._m_f, self._c, self._k = m.m_f, m.c, m.k
        self._u_f_max, self._u_c_max = design.u_f_max, design.u_c_max
        self._a_dec = design.decoupling.pole
        self.f_dec = 0.0
        self.n = 0
        self.u_f = self.u_c = 0.0
        self.r_c = self.sigma = 0.0
        self.xhat_f = self.xhat_c = self.xhatdot_c = 0.0
        self.u_ff = self.u_pid = self.u_dec = 0.0

    def _reset_fine(self, x_f0: float) -> None:
        x_f0 = float(x_f0)
        if not math.isfinite(x_f0):
            raise ValueError(f"reset: x_f0 must be finite, got {x_f0!r}")
        self.kalman.reset(x_f0)
        self.pid.reset()
        self.f_dec = 0.0
        self.n = 0
        self.u_f = self.u_c = 0.0
        self.r_c = x_f0
        self.sigma = 0.0
        self.xhat_f = self.xhat_c = x_f0
        self.xhatdot_c = 0.0
        self.u_ff = self._k * x_f0 / self._k_af
        self.u_pid = 0.0
        self.u_dec = -self.u_ff

    def _fine(self, x_f: float, r: float, r_d: float, r_dd: float) -> float:
        """Kalman update, then u_f = PID + feedforward + decoupling (unlimited), tick n.

        Raises ValueError on a non-finite input (before any state changes) and counts the step.
        """
        s = x_f + r + r_d + r_dd
        if s - s != 0.0:  # nan or inf anywhere
            raise non_finite_input(self.n, x_f, r, r_d, r_dd)
        self.n += 1
        kal = self.kalman
        kal.step(x_f, self.u_f, self.u_c)  # u[n-1]: the commands applied over the last tick
        self.xhat_f, self.xhat_c, self.xhatdot_c = kal.xf, kal.xc, kal.vc
        # fine feedback: tamed PID (12) on e = r - x_f
        self.u_pid = u_pid = self.pid.step(r - x_f)
        # fine feedforward K_af^-1 P_f^-1 (4): (m_f r'' + c r' + k r)/K_af
        self.u_ff = u_ff = (self._m_f * r_dd + self._c * r_d + self._k * r) / self._k_af
        # decoupling "prefilter" K_af^-1 P_d (6) on the estimates: cancels the coupling force of (2),
        # applied as feedforward + LPF[P_d (r - xhat_c)] (dsa_mj.control.dsa explains the low-pass)
        f_rel = self._k * (r - kal.xc) + self._c * (r_d - kal.vc)
        self.f_dec = self._a_dec * self.f_dec + (1.0 - self._a_dec) * f_rel
        self.u_dec = u_dec = (self.f_dec - self._c * r_d - self._k * r) / self._k_af
        return u_pid + u_ff + u_dec

    def _limit(self, u_f: float, u_c: float) -> tuple[float, float]:
        lf, lc = self._u_f_max, self._u_c_max
        u_f = lf if u_f > lf else (-lf if u_f < -lf else u_f)
        u_c = lc if u_c > lc else (-lc if u_c < -lc else u_c)
        if u_f - u_f != 0.0 or u_c - u_c != 0.0:  # nan/inf: comparisons above let NaN through
            raise non_finite_command(self.n, u_f, u_c)
        self.u_f, self.u_c = u_f, u_c
        return u_f, u_c


class FineOnlyController(_FinePart):
    """The fine part of Fig. 12(a) alone (coarse actuator off, u_c = 0 V), holding r = x0 (m):
    Kalman filter, tamed PID, feedforward and decoupling exactly as the DSA controller runs them.
    For the fine loop's sensitivity measured on the rig (Fig. 8). ``step(y)``: x_f seen (m) ->
    (u_f, u_c) in V."""

    def reset(self, x_f0: float = 0.0) -> None:
        self._reset_fine(x_f0)
        self._x0 = float(x_f0)

    def step(self, x_f: float) -> tuple[float, float]:
        return self._limit(self._fine(x_f, self._x0, 0.0, 0.0), 0.0)


class ReferenceDSAController(_FinePart):
    """Fig. 12(a): tamed PID + feedforward + decoupling on the fine actuator, SMC on the coarse one.

    The composition and the reasons for each choice are in :mod:`dsa_mj.control.dsa`: Kalman filter;
    decoupling and fine feedforward as (m_f r'' + LPF[P_d (r - xhat_c)])/K_af; tamed PID on r - x_f;
    r_c = G_ffc((1 - alpha) r + alpha x_f) (blend first, shape after); SMC on r_c, xhat_c, xhatdot_c.
    """

    def __init__(self, design: Design):
        super().__init__(design)
        self.smc = SlidingModeController(design.smc)
        self.gffc = ShapingFilter(design.gffc)
        self._alpha = design.alpha
        self.reset(0.0)

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m): every state consistent, commands zero."""
        self._reset_fine(x_f0)
        self.smc.reset(float(x_f0))
        self.gffc.reset(float(x_f0))

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        """Tick n: measured x_f (m), reference r, r', r'' (m, m/s, m/s^2) -> (u_f, u_c) in V."""
        u_f = self._fine(x_f, r, r_d, r_dd)
        a = self._alpha
        self.r_c = r_c = self.gffc.step((1.0 - a) * r + a * x_f)  # blend first, shape after
        smc = self.smc
        u_c = smc.step(r_c, self.xhat_c, self.xhatdot_c)
        self.sigma = smc.sigma
        return self._limit(u_f, u_c)


class ReferenceBenchmarkController(_FinePart):
    """Fig. 12(b): the same fine part; a lead-lag (Sec. 4.5) on the coarse actuator.

    Master-slave (alpha = 1, no shaping filter): r_c = x_f and e_c = r_c - xhat_c. The coarse
    feedforward is added to the control input instead: u_c = C_ll e_c + m_c r''/K_ac.
    ``sigma`` stays 0 (there is no sliding surface).
    """

    def __init__(self, design: Design):
        super().__init__(design)
        self.leadlag = LeadLag(design.leadlag)
        self._m_c_over_K_ac = design.model.m_c / design.model.K_ac
        self.u_ll = 0.0
        self.reset(0.0)

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m)."""
        self._reset_fine(x_f0)
        self.leadlag.reset()
        self.u_ll = 0.0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        """Tick n: measured x_f (m), reference r, r', r'' (m, m/s, m/s^2) -> (u_f, u_c) in V."""
        u_f = self._fine(x_f, r, r_d, r_dd)
        self.r_c = x_f  # alpha = 1: the coarse actuator follows the fine one
        self.u_ll = u_ll = self.leadlag.step(x_f - self.xhat_c)
        return self._limit(u_f, u_ll + self._m_c_over_K_ac * r_dd)
