"""Reference trajectories r(t) of Sec. 4.6: Tr1 (linear acceleration), Tr2 and Tr3 (minimum jerk).

Every trajectory is a point-to-point move of ``distance_m`` (m, signed) from ``start_m`` (m),
beginning at ``t0_s`` (s) and lasting ``duration_s`` (s). The reference sits at ``start_m``
before ``t0_s`` and at ``end_m`` from ``t_end_s`` on. Position r (m), velocity r_d (m/s) and
acceleration r_dd (m/s^2) are exact closed forms, for the feedforward (m_f r'' + c r' + k r)/K_af.

Two evaluation paths that agree bit for bit (tested):

* ``evaluate(t)``: numpy, vectorised over an array of times of any shape (precompute a run);
* ``at(t)``: plain floats, for one tick of a 20 kHz loop without numpy's per-call overhead.

Where the acceleration of Tr1 jumps, the value is the right-hand limit (intervals are half-open,
[t_a, t_b)), matching a command computed at n Ts and held for a tick (the timing contract,
dsa_mj/rig.py: over [n Ts + d, (n+1) Ts + d));
a time within ``BREAKPOINT_SNAP_S`` of a jump counts as on it, so rounding in n Ts or in
t0 + 0.1 + 0.2 cannot pick the wrong side.

This module never imports mujoco.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# --------------------------------------------------------------------------------------------
# The paper's trajectory constants (Sec. 4.6). Not (yet) in params.py: defined here only.
# --------------------------------------------------------------------------------------------
TRAVEL_DISTANCE_M = 0.1  # L: positioning over 100 mm
TR1_T_ACC_S = 0.1  # Tr1: 100 ms acceleration and 100 ms deceleration
TR1_T_CONST_S = 0.2  # Tr1: 200 ms at constant velocity (0.33 m/s)
TR2_DURATION_S = 0.55  # Tr2: minimum jerk, T = 550 ms (peak speed 0.34 m/s)
TR3_DURATION_S = 5.0  # Tr3: slow minimum jerk, T = 5 s

# Times within this of a breakpoint of Tr1's acceleration count as on it (right-hand value): far
# above float rounding of tick times, far below a 50 us tick; the error it admits is a * 1e-9 s.
BREAKPOINT_SNAP_S = 1e-9


def _finite(name: str, value: object) -> float:
    """``value`` as a float, or a ValueError naming it if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def _positive(name: str, value: object) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0 s, got {v!r}")
    return v


@dataclass(frozen=True, kw_only=True)
class Trajectory(ABC):
    """A rest-to-rest move r(t). Units: m, s.

    distance_m: signed travel L, m (negative moves back, e.g. 100 mm -> 0).
    duration_s: travel time T, s (> 0).
    t0_s: start of the move, s.  start_m: position before the move, m.  name: a label ("Tr1").
    """

    distance_m: float
    duration_s: float
    t0_s: float = 0.0
    start_m: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "distance_m", _finite("distance_m", self.distance_m))
        object.__setattr__(self, "duration_s", _positive("duration_s", self.duration_s))
        object.__setattr__(self, "t0_s", _finite("t0_s", self.t0_s))
        object.__setattr__(self, "start_m", _finite("start_m", self.start_m))

    # -- the profile of one subclass: displacement from start_m, and its derivatives ----------
    @abstractmethod
    def _profile(self, dt, clip: Callable, select: Callable):
        """(r - start_m, r_d, r_dd) at dt = t - t0_s; works on floats and arrays alike."""

    @property
    @abstractmethod
    def v_max_m_per_s(self) -> float:
        """Peak speed max |r_d|, m/s."""

    @property
    @abstractmethod
    def a_max_m_per_s2(self) -> float:
        """Peak acceleration max |r_dd|, m/s^2."""

    @property
    def end_m(self) -> float:
        """Final position start_m + distance_m, m."""
        return self.start_m + self.distance_m

    @property
    def t_end_s(self) -> float:
        """Arrival time t0_s + duration_s, s (the reference reaches end_m here)."""
        return self.t0_s + self.duration_s

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, r_d, r_dd) at times t (s; scalar or array of any shape), in m, m/s, m/s^2.

        Each output has the shape of ``t`` (a numpy scalar for a scalar ``t``).
        """
        t = np.asarray(t, dtype=float)
        if not np.isfinite(t).all():
            raise ValueError("t must be finite (no nan or inf)")
        d, v, a = self._profile(t - self.t0_s, _np_clip, _np_select)
        shape = t.shape
        r = np.broadcast_to(self.start_m + d, shape).copy()
        r_d = np.broadcast_to(v, shape).astype(float)
        r_dd = np.broadcast_to(a, shape).astype(float)
        return r[()], r_d[()], r_dd[()]

    def at(self, t: float) -> tuple[float, float, float]:
        """(r, r_d, r_dd) at one time t (s) as plain floats: the per-tick fast path."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        d, v, a = self._profile(t - self.t0_s, _py_clip, _py_select)
        return self.start_m + d, float(v), float(a)


def _np_clip(x, lo, hi):
    return np.clip(x, lo, hi)


def _py_clip(x, lo, hi):
    return min(max(x, lo), hi)


def _np_select(conditions, choices, default):
    return np.select(conditions, choices, default)


def _py_select(conditions, choices, default):
    for cond, choice in zip(conditions, choices, strict=True):
        if cond:
            return choice
    return default


@dataclass(frozen=True, kw_only=True)
class LinearAccelerationTrajectory(Trajectory):
    """Bang-bang acceleration with a cruise (Tr1): +a over t_acc_s, coast at v, -a over t_acc_s.

    duration_s = 2 t_acc_s + t_const_s; v = L / (T - t_acc); a = v / t_acc. Position and
    velocity are continuous; the acceleration jumps (infinite jerk), which is why Tr1 excites
    the rig's resonances (Sec. 4.6).
    """

    t_acc_s: float

    def __post_init__(self) -> None:
        super().__post_init__()
        t_acc = _positive("t_acc_s", self.t_acc_s)
        if 2.0 * t_acc > self.duration_s:
            raise ValueError(
                f"2 t_acc_s = {2 * t_acc!r} s exceeds duration_s = {self.duration_s!r} s "
                "(the constant-velocity time would be negative)"
            )
        object.__setattr__(self, "t_acc_s", t_acc)

    @property
    def t_const_s(self) -> float:
        """Time at constant velocity, s."""
        return self.duration_s - 2.0 * self.t_acc_s

    @property
    def _v(self) -> float:  # signed cruise velocity, m/s
        return self.distance_m / (self.duration_s - self.t_acc_s)

    @property
    def v_max_m_per_s(self) -> float:
        return abs(self._v)

    @property
    def a_max_m_per_s2(self) -> float:
        return abs(self._v) / self.t_acc_s

    def _profile(self, dt, clip, select):
        ta, T, v, L = self.t_acc_s, self.duration_s, self._v, self.distance_m
        a = v / ta  # signed acceleration, m/s^2
        tau = clip(dt, 0.0, T)  # the snap band just before t0 evaluates at t0, not before it
        rem = T - tau  # time to go
        # half-open phases: rest | +a on [0, ta) | cruise on [ta, T - ta) | -a on [T - ta, T) | rest;
        # each breakpoint is moved BREAKPOINT_SNAP_S earlier, so that a tick time n*Ts that lands
        # on it up to rounding (0.1 + 0.2 != 0.3) takes the right-hand value
        eps = BREAKPOINT_SNAP_S
        phases = [dt < -eps, dt < ta - eps, dt < T - ta - eps, dt < T - eps]
        d = select(phases, [0.0, 0.5 * a * tau * tau, 0.5 * v * ta + v * (tau - ta),
                            L - 0.5 * a * rem * rem], L)
        vel = select(phases, [0.0, a * tau, v, a * rem], 0.0)
        accel = select(phases, [0.0, a, 0.0, -a], 0.0)
        return d, vel, accel


@dataclass(frozen=True, kw_only=True)
class MinimumJerkTrajectory(Trajectory):
    """Minimum jerk move (27): r = L {6 (t/T)^5 - 15 (t/T)^4 + 10 (t/T)^3} (Tr2, Tr3).

    Position, velocity and acceleration are continuous; peak speed 15/8 L/T at T/2,
    peak acceleration 10/sqrt(3) L/T^2 at t/T = 1/2 -+ sqrt(3)/6.
    """

    @property
    def v_max_m_per_s(self) -> float:
        return 15.0 / 8.0 * abs(self.distance_m) / self.duration_s

    @property
    def a_max_m_per_s2(self) -> float:
        return 10.0 / math.sqrt(3.0) * abs(self.distance_m) / self.duration_s**2

    def _profile(self, dt, clip, select):
        T, L = self.duration_s, self.distance_m
        s = clip(dt / T, 0.0, 1.0)  # normalised time; clipping holds r at the ends
        # (27) and its first two derivatives, in Horner / factored form (same ops on both paths)
        d = L * (s * s * s * (10.0 + s * (-15.0 + 6.0 * s)))
        q = s * (1.0 - s)
        vel = (L / T) * (30.0 * q * q)
        accel = (L / (T * T)) * (60.0 * q * (1.0 - 2.0 * s))
        return d, vel, accel


# --------------------------------------------------------------------------------------------
# Constructors
# --------------------------------------------------------------------------------------------


def linear_acceleration(
    distance_m: float = TRAVEL_DISTANCE_M,
    t_acc_s: float = TR1_T_ACC_S,
    t_const_s: float = TR1_T_CONST_S,
    t0_s: float = 0.0,
    start_m: float = 0.0,
    name: str = "",
) -> LinearAccelerationTrajectory:
    """Linear acceleration curve: t_acc_s up, t_const_s at constant velocity, t_acc_s down (m, s)."""
    t_acc = _positive("t_acc_s", t_acc_s)
    t_const = _finite("t_const_s", t_const_s)
    if t_const < 0.0:
        raise ValueError(f"t_const_s must be >= 0 s, got {t_const!r}")
    return LinearAccelerationTrajectory(distance_m=distance_m, duration_s=2.0 * t_acc + t_const,
                                        t_acc_s=t_acc, t0_s=t0_s, start_m=start_m, name=name)


def minimum_jerk(
    distance_m: float = TRAVEL_DISTANCE_M,
    duration_s: float = TR2_DURATION_S,
    t0_s: float = 0.0,
    start_m: float = 0.0,
    name: str = "",
) -> MinimumJerkTrajectory:
    """Minimum jerk trajectory (27) over distance_m (m) in duration_s (s)."""
    return MinimumJerkTrajectory(distance_m=distance_m, duration_s=duration_s, t0_s=t0_s,
                                 start_m=start_m, name=name)


def tr1(t0_s: float = 0.0) -> LinearAccelerationTrajectory:
    """The paper's Tr1: 100 mm, 100/200/100 ms, 0.333 m/s (Sec. 4.6)."""
    return linear_acceleration(t0_s=t0_s, name="Tr1")


def tr2(t0_s: float = 0.0) -> MinimumJerkTrajectory:
    """The paper's Tr2: 100 mm minimum jerk, T = 550 ms, 0.341 m/s peak (Sec. 4.6)."""
    return minimum_jerk(duration_s=TR2_DURATION_S, t0_s=t0_s, name="Tr2")


def tr3(t0_s: float = 0.0) -> MinimumJerkTrajectory:
    """The paper's Tr3: 100 mm minimum jerk, T = 5 s (slow; the control comparison of Fig. 13)."""
    return minimum_jerk(duration_s=TR3_DURATION_S, t0_s=t0_s, name="Tr3")


PAPER_TRAJECTORIES: dict[str, Callable[[float], Trajectory]] = {"tr1": tr1, "tr2": tr2, "tr3": tr3}


def paper_trajectory(name: str, t0_s: float = 0.0) -> Trajectory:
    """One of the paper's trajectories by name ("tr1", "Tr2", ...), starting at t0_s (s)."""
    try:
        make = PAPER_TRAJECTORIES[name.lower()]
    except (KeyError, AttributeError):
        known = ", ".join(PAPER_TRAJECTORIES)
        raise ValueError(f"unknown trajectory {name!r}; choose one of: {known}") from None
    return make(t0_s)
