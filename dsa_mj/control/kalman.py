"""Steady-state Kalman filter on the 4-state DSA model (8)-(9) (Sec. 4.1), current-estimate form.

State x = [x_f, xdot_f, x_c, xdot_c] (m, m/s, m, m/s); inputs u = [u_f, u_c] (V); output y = x_f (m).
At tick n, with u[n-1] the last command and y[n] the measurement: over the tick from (n-1) Ts to
n Ts the DAC held u[n-2] for the command delay d, then u[n-1] (the timing contract, dsa_mj/rig.py), so

    x[n|n-1] = Ad x[n-1|n-1] + B0 u[n-1] + B1 u[n-2]   (8) behind the delayed zero-order hold
    x[n|n]   = x[n|n-1] + M (y[n] - C x[n|n-1])        steady-state kalmd gain M, C = [1 0 0 0]

(B1 = 0 for d = 0; the filter keeps u[n-2] itself, from the previous ``step``.)

The control at tick n uses x[n|n] (the current estimate): it already contains y[n].
Coefficients from :class:`dsa_mj.design.KalmanDesign`, unrolled into scalars.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import KalmanDesign



class SteadyStateKalman:
    """Current-estimate steady-state Kalman filter. After ``step``: ``xf, vf, xc, vc`` = x[n|n]."""

    def __init__(self, kd: KalmanDesign):
        if tuple(kd.C) != (1.0, 0.0, 0.0, 0.0):
            raise ValueError(f"SteadyStateKalman expects y = x_f (C = [1 0 0 0]), got C = {kd.C}")
        (self._a00, self._a01, self._a02, self._a03), (self._a10, self._a11, self._a12, self._a13), \
            (self._a20, self._a21, self._a22, self._a23), (self._a30, self._a31, self._a32, self._a33) = kd.Ad
        (self._b00, self._b01), (self._b10, self._b11), (self._b20, self._b21), (self._b30, self._b31) = kd.B0
        (self._d00, self._d01), (self._d10, self._d11), (self._d20, self._d21), (self._d30, self._d31) = kd.B1
        self._u_f2 = self._u_c2 = 0.0  # u[n-2]
        self._m0, self._m1, self._m2, self._m3 = kd.M
        self.xf = self.vf = self.xc = self.vc = 0.0
        self.innovation = 0.0

    def reset(self, x_f0: float = 0.0, x_c0: float | None = None) -> None:
        """At rest: x[-1|-1] = [x_f0, 0, x_c0, 0] (x_c0 defaults to x_f0, the lens centred).

        At rest with u = 0 this is an equilibrium of (8), so the first prediction keeps it.
        """
        self.xf = float(x_f0)
        self.xc = float(x_f0 if x_c0 is None else x_c0)
        self.vf = self.vc = 0.0
        self.innovation = 0.0
        self._u_f2 = self._u_c2 = 0.0

    def step(self, y: float, u_f: float, u_c: float) -> None:
        """Tick n: y = x_f[n] (m); u_f, u_c = u[n-1], the last commands applied (V)."""
        xf, vf, xc, vc = self.xf, self.vf, self.xc, self.vc
        u_f2, u_c2 = self._u_f2, self._u_c2
        self._u_f2, self._u_c2 = u_f, u_c
        # x[n|n-1] = Ad x[n-1|n-1] + B0 u[n-1] + B1 u[n-2]
        pf = (self._a00 * xf + self._a01 * vf + self._a02 * xc + self._a03 * vc
              + self._b00 * u_f + self._b01 * u_c + self._d00 * u_f2 + self._d01 * u_c2)
        pv = (self._a10 * xf + self._a11 * vf + self._a12 * xc + self._a13 * vc
              + self._b10 * u_f + self._b11 * u_c + self._d10 * u_f2 + self._d11 * u_c2)
        pc = (self._a20 * xf + self._a21 * vf + self._a22 * xc + self._a23 * vc
              + self._b20 * u_f + self._b21 * u_c + self._d20 * u_f2 + self._d21 * u_c2)
        pw = (self._a30 * xf + self._a31 * vf + self._a32 * xc + self._a33 * vc
              + self._b30 * u_f + self._b31 * u_c + self._d30 * u_f2 + self._d31 * u_c2)
        # x[n|n] = x[n|n-1] + M (y[n] - x_f[n|n-1])
        self.innovation = e = y - pf
        self.xf = pf + self._m0 * e
        self.vf = pv + self._m1 * e
        self.xc = pc + self._m2 * e
        self.vc = pw + self._m3 * e
