"""The controllers identification runs in the loop (dsa_mj.loop Controller objects, Python).

Each adds known signals at tick n and keeps them in ``injected`` (arrays indexed by tick):

* :class:`FineHold` -- the fine loop as the DSA controller runs it (tamed PID (12), Kalman filter,
  feedforward and decoupling: :class:`dsa_mj.control.reference.FineOnlyController`, designed from the
  prior) holding the lens where it starts, coarse actuator off (the carriage sits on its bearings).
  ``e_f`` is added to u_f at the plant input, ``d_f`` to the x_f the controller sees (an output
  disturbance: y = x_f + d).
* :class:`CarriageTracker` -- a PID on the evaluation interferometer x_c with mass feedforward, that
  makes the carriage follow the loop's reference r(t) (constant-velocity moves); ``e_c`` is added to
  u_c, ``e_f`` to u_f (the lens is otherwise left on its suspension, u_f = 0).
* :class:`Idle` -- both outputs at 0 V.

Identification controllers read x_c from the :class:`~dsa_mj.identification.session.RigView` they
are bound to (the loop hands a controller x_f only). Units: m, V, s.
"""

from __future__ import annotations

import math

import numpy as np

from dsa_mj.control.reference import FineOnlyController


def _signal(x: np.ndarray | None) -> list[float]:
    return [] if x is None else np.asarray(x, dtype=float).tolist()


class _Injecting:
    """What the loop records of a controller, and the per-tick injected signals."""

    def __init__(self, **signals: np.ndarray | None):
        self.r_c = self.sigma = self.xhat_c = 0.0
        self.injected = {k: np.asarray(v, dtype=float) for k, v in signals.items() if v is not None}
        self._lists = {k: _signal(v) for k, v in signals.items()}
        self.n = 0
        self.view = None

    def bind(self, view) -> None:
        """The rig view whose last measured x_c the controller may read."""
        self.view = view

    def _at(self, name: str, n: int) -> float:
        s = self._lists[name]
        return s[n] if n < len(s) else 0.0


class Idle(_Injecting):
    """u_f = u_c = 0 V (both actuators off, Sec. 3.3)."""

    def __init__(self):
        super().__init__()

    def reset(self, x_f0: float = 0.0) -> None:
        self.n = 0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        self.n += 1
        return 0.0, 0.0


class FineHold(_Injecting):
    """The implemented fine loop holding the lens at its start, u_c = 0; e_f at u_f, d_f on x_f (V, m)."""

    def __init__(self, design, e_f: np.ndarray | None = None, d_f: np.ndarray | None = None):
        super().__init__(e_f=e_f, d_f=d_f)
        self.fine = FineOnlyController(design)

    def reset(self, x_f0: float = 0.0) -> None:
        self.fine.reset(x_f0)
        self.n = 0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        n = self.n
        self.n = n + 1
        u_f, _ = self.fine.step(x_f + self._at("d_f", n))
        self.xhat_c = self.fine.xhat_c
        return u_f + self._at("e_f", n), 0.0


class CarriageTracker(_Injecting):
    """u_c = (m_c r'' + PID(r - x_c) + d_c)/K_ac + e_c, with the prior m_c, K_ac; u_f = e_f.

    PID: a double integrator m_c s^2 closed at ``bandwidth_hz`` with damping ratio 0.7, the
    integral a fifth of the bandwidth (removes the friction offset); 0 Hz: no feedback at all; the
    velocity is the backward difference of x_c low-passed at ``velocity_lpf_hz``. ``friction_ff_N``:
    a constant force in the direction of the reference velocity (the expected Coulomb level), optional.
    """

    def __init__(self, m_c_kg: float, K_ac_N_per_V: float, fs: float, bandwidth_hz: float = 20.0,
                 e_c: np.ndarray | None = None, e_f: np.ndarray | None = None, friction_ff_N: float = 0.0,
                 velocity_lpf_hz: float = 500.0):
        super().__init__(e_c=e_c, e_f=e_f)
        w = 2 * math.pi * bandwidth_hz
        self._kp, self._kd, self._ki = m_c_kg * w * w, 2 * 0.7 * w * m_c_kg, m_c_kg * w * w * w / 5.0
        self._m_c, self._inv_K = m_c_kg, 1.0 / K_ac_N_per_V
        self._ts = 1.0 / fs
        self._a_v = math.exp(-2 * math.pi * velocity_lpf_hz / fs)
        self._f_ff = friction_ff_N
        self.reset()

    def reset(self, x_f0: float = 0.0) -> None:
        self.n = 0
        self._x_prev = None
        self._v = 0.0
        self._integral = 0.0

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        n = self.n
        self.n = n + 1
        x_c = self.view.x_c
        if self._x_prev is not None:
            v_raw = (x_c - self._x_prev) / self._ts
            self._v = self._a_v * self._v + (1.0 - self._a_v) * v_raw
        self._x_prev = x_c
        err = r - x_c
        self._integral += err * self._ts
        force = (self._m_c * r_dd + self._kp * err + self._kd * (r_d - self._v) + self._ki * self._integral
                 + (math.copysign(self._f_ff, r_d) if r_d != 0.0 else 0.0))
        self.r_c = r
        self.xhat_c = x_c
        return self._at("e_f", n), force * self._inv_K + self._at("e_c", n)
