"""Sliding mode control of the coarse actuator (Sec. 4.3, Fig. 9) at 20 kHz.

Augmented state (17)-(18): x_a = [e_i, x_c, xdot_c, x_lpf1, x_lpf2], e_i = int (r_c - x_c) dt.
The coarse states come from the Kalman filter (xhat_c, xhatdot_c); e_i and x_lpf are this
controller's own states. At tick n:

    u_c[n]   = C_lpf x_lpf[n]                                     (15)
    sigma[n] = S x_a[n]                                           (19), S of (22)
    u_eq[n]  = -(S B_au)^-1 (S A_a x_a[n] + S B_ar r_c[n])        (20)
    u_sw[n]  = -k_sw1 sigma/(|sigma| + eps) - k_sw2 sigma         (24), relay smoothed (Fig. 11)
    u_a[n]   = u_eq[n] + u_sw[n]                                  (23)
    x_lpf[n+1] = Phi x_lpf[n] + Gamma u_a[n]                      (15), exact ZOH of u_a
    e_i[n+1]   = e_i[n] + Ts (r_c[n] - xhat_c[n])                 forward Euler of the integrator

u_c[n] depends on u_a up to n-1 only (the LPF is strictly proper), so the command is available
before sigma is evaluated. Coefficients from :class:`dsa_mj.design.SMCDesign`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import SMCDesign



class SlidingModeController:
    """Coarse SMC. ``step(r_c, xhat_c, xhatdot_c)`` (m, m, m/s) returns u_c (V).

    After ``step``: ``sigma``, ``u_eq``, ``u_sw``, ``u_a`` (V), ``e_i`` (m s), ``x_lpf1``, ``x_lpf2``.
    """

    def __init__(self, smc: SMCDesign):
        self._s0, self._s1, self._s2, self._s3, self._s4 = smc.S
        self._g0, self._g1, self._g2, self._g3, self._g4 = smc.ueq_x
        self._gr = smc.ueq_r
        self._k1, self._k2, self._eps = smc.k_sw1_V, smc.k_sw2, smc.eps
        (self._p11, self._p12), (self._p21, self._p22) = smc.lpf_Phi
        self._q1, self._q2 = smc.lpf_Gamma
        self._c1, self._c2 = smc.lpf_C
        self._ts = smc.ts
        if self._s0 == 0.0:
            raise ValueError("S[0] = 0: the sliding surface has no integral action")
        self.e_i = self.x_lpf1 = self.x_lpf2 = 0.0
        self.sigma = self.u_eq = self.u_sw = self.u_a = self.u_c = 0.0

    def reset(self, x_c0: float = 0.0) -> None:
        """At rest at x_c = r_c = x_c0 (m): x_lpf = 0, u_c = 0 and e_i chosen so that sigma = 0."""
        self.x_lpf1 = self.x_lpf2 = 0.0
        self.e_i = -self._s1 * float(x_c0) / self._s0
        self.sigma = self.u_eq = self.u_sw = self.u_a = self.u_c = 0.0

    def step(self, r_c: float, x_c: float, v_c: float) -> float:
        """Tick n: coarse reference r_c (m), estimates xhat_c (m), xhatdot_c (m/s); returns u_c (V)."""
        e_i, l1, l2 = self.e_i, self.x_lpf1, self.x_lpf2
        self.u_c = u_c = self._c1 * l1 + self._c2 * l2  # (15)
        self.sigma = sigma = (self._s0 * e_i + self._s1 * x_c + self._s2 * v_c
                              + self._s3 * l1 + self._s4 * l2)  # (19)
        self.u_eq = u_eq = (self._g0 * e_i + self._g1 * x_c + self._g2 * v_c + self._g3 * l1
                            + self._g4 * l2 + self._gr * r_c)  # (20)
        self.u_sw = u_sw = -self._k1 * sigma / (abs(sigma) + self._eps) - self._k2 * sigma  # (24)
        self.u_a = u_a = u_eq + u_sw  # (23)
        self.x_lpf1 = self._p11 * l1 + self._p12 * l2 + self._q1 * u_a  # (15), ZOH
        self.x_lpf2 = self._p21 * l1 + self._p22 * l2 + self._q2 * u_a
        self.e_i = e_i + self._ts * (r_c - x_c)
        return u_c
