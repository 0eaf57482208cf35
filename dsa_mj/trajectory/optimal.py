"""Time-optimal, jerk-limited moves from ruckig, as :class:`~dsa_mj.trajectory.moves.Trajectory`.

Given the speed limit v_max (m/s), the acceleration limits while speeding up (a_max) and while
braking (a_brake_max, m/s^2), and the jerk limit j_max (m/s^3), ruckig's offline API
(``Ruckig(1).calculate(InputParameter, Trajectory)``) returns the shortest rest-to-rest move from
``start_m`` to ``target_m``: at most seven phases of constant jerk j_k in {-j_max, 0, +j_max}
(jerk up, hold a, jerk down, cruise, jerk down, hold -a, jerk up). A limit that the move never
reaches (a short move, a soft jerk) shortens its phase to zero.

Evaluation is closed-form from ruckig's phase table (duration t_k, jerk j_k, and the state
p_k, v_k, a_k at the start of each phase): within phase k, at s = t - t0 - T_k,

    r   = start + p_k + s (v_k + s (a_k / 2 + s j_k / 6))
    r'  = v_k + s (a_k + s j_k / 2)
    r'' = a_k + s j_k

which is ruckig's own integration (``Trajectory.at_time`` agrees to rounding; tested), vectorised
over a tick array through the same ``_profile`` as Tr1-Tr3: ``evaluate`` and ``at`` agree bit
for bit, and 50 000 ticks take about a millisecond instead of ~25 ms of per-sample ``at_time``.
r, r' and r'' are continuous (only the jerk jumps); phases are half-open, [T_k, T_k+1).

A move file (TOML) holds the limits, the start and target and the ruckig version that computed
it; :func:`load_move` rebuilds the same move bit for bit (ruckig is deterministic) and refuses a
file whose recorded duration the installed ruckig does not reproduce.

This module never imports mujoco.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib.metadata import version as package_version
from pathlib import Path
from typing import Any

import ruckig

from dsa_mj.params import ConfigError, RigParams
from dsa_mj.runtime.toml_files import write_toml
from dsa_mj.trajectory.moves import Trajectory

#: the format tag of a move file (first key of the file)
MOVE_FORMAT = "dsa-mj move 1"
#: a reloaded move must reproduce the recorded duration to this, s (a different ruckig may not)
DURATION_MATCH_S = 1e-12
N_PHASES = 7


def ruckig_version() -> str:
    """The installed ruckig's version (e.g. "0.19.4")."""
    return package_version("ruckig")


def _limit(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return v


@dataclass(frozen=True)
class JerkLimits:
    """Kinematic limits of a move, SI units, all > 0.

    v_max_m_per_s: |r'| bound. a_max_m_per_s2: |r''| bound while speeding up.
    j_max_m_per_s3: |r'''| bound. a_brake_max_m_per_s2: |r''| bound while braking (default
    a_max; the bearing friction opposes the motion, so braking needs less motor force).
    """

    v_max_m_per_s: float
    a_max_m_per_s2: float
    j_max_m_per_s3: float
    a_brake_max_m_per_s2: float | None = None

    def __post_init__(self) -> None:
        for name in ("v_max_m_per_s", "a_max_m_per_s2", "j_max_m_per_s3"):
            object.__setattr__(self, name, _limit(name, getattr(self, name)))
        brake = self.a_max_m_per_s2 if self.a_brake_max_m_per_s2 is None else self.a_brake_max_m_per_s2
        object.__setattr__(self, "a_brake_max_m_per_s2", _limit("a_brake_max_m_per_s2", brake))

    def to_dict(self) -> dict[str, float]:
        return {
            "v_max_m_per_s": self.v_max_m_per_s,
            "a_max_m_per_s2": self.a_max_m_per_s2,
            "a_brake_max_m_per_s2": self.a_brake_max_m_per_s2,
            "j_max_m_per_s3": self.j_max_m_per_s3,
        }


@dataclass(frozen=True, kw_only=True)
class JerkLimitedTrajectory(Trajectory):
    """ruckig's time-optimal rest-to-rest move over distance_m from start_m under ``limits``.

    duration_s is computed (not given). Build it with :func:`time_optimal` (start and target).
    """

    limits: JerkLimits
    duration_s: float = field(init=False, default=math.nan)
    # ruckig's phase table: durations, jerks, and the state at each phase's start (displacement
    # from start_m, velocity, acceleration), and the phase start times from t0_s
    phase_durations_s: tuple[float, ...] = field(init=False, repr=False)
    phase_jerks_m_per_s3: tuple[float, ...] = field(init=False, repr=False)
    _p0: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _v0: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _a0: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _t_start: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.limits, JerkLimits):
            raise ValueError(f"limits must be a JerkLimits, got {self.limits!r}")
        distance = float(self.distance_m)
        if not math.isfinite(distance) or distance == 0.0:
            raise ValueError(f"distance_m must be finite and non-zero (start != target), got {distance!r}")
        profile = _ruckig_profile(float(self.start_m), distance, self.limits)
        t = tuple(float(x) for x in profile.t)
        starts, acc = [], 0.0
        for tk in t:
            starts.append(acc)
            acc += tk
        set_ = object.__setattr__
        set_(self, "duration_s", acc)
        set_(self, "phase_durations_s", t)
        set_(self, "phase_jerks_m_per_s3", tuple(float(x) for x in profile.j))
        start = float(self.start_m)
        set_(self, "_p0", tuple(float(x) - start for x in profile.p[:N_PHASES]))
        set_(self, "_v0", tuple(float(x) for x in profile.v[:N_PHASES]))
        set_(self, "_a0", tuple(float(x) for x in profile.a[:N_PHASES]))
        set_(self, "_t_start", tuple(starts))
        super().__post_init__()

    @property
    def v_max_m_per_s(self) -> float:
        """Peak speed max |r'|, m/s (at a phase start or where r'' crosses zero inside a phase)."""
        peak = max(abs(v) for v in (*self._v0, 0.0))
        for tk, jk, vk, ak in zip(
            self.phase_durations_s, self.phase_jerks_m_per_s3, self._v0, self._a0, strict=True
        ):
            s = -ak / jk if jk != 0.0 else math.nan  # where r'' = 0
            if 0.0 < s < tk:
                peak = max(peak, abs(vk + s * (ak + s * jk / 2.0)))
            peak = max(peak, abs(vk + tk * (ak + tk * jk / 2.0)))
        return peak

    @property
    def a_max_m_per_s2(self) -> float:
        """Peak acceleration max |r''|, m/s^2 (piecewise linear: at a phase boundary)."""
        ends = (
            a + t * j
            for a, t, j in zip(self._a0, self.phase_durations_s, self.phase_jerks_m_per_s3, strict=True)
        )
        return max(abs(a) for a in (*self._a0, *ends))

    @property
    def peak_accelerations_m_per_s2(self) -> tuple[float, float]:
        """(peak |r''| speeding up, peak |r''| braking), m/s^2: r'' along the move and against it
        (piecewise linear: at a phase boundary); what ``limits.a_max`` and ``a_brake_max`` bound."""
        sign = 1.0 if self.distance_m > 0.0 else -1.0
        ends = (
            a + t * j
            for a, t, j in zip(self._a0, self.phase_durations_s, self.phase_jerks_m_per_s3, strict=True)
        )
        values = [sign * a for a in (*self._a0, *ends)]
        return max(0.0, *values), max(0.0, *(-a for a in values))

    @property
    def j_max_m_per_s3(self) -> float:
        """Peak jerk max |r'''| over the phases of non-zero length, m/s^3."""
        return max(
            (
                abs(j)
                for j, t in zip(self.phase_jerks_m_per_s3, self.phase_durations_s, strict=True)
                if t > 0.0
            ),
            default=0.0,
        )

    def _profile(self, dt, clip, select):
        tau = clip(dt, 0.0, self.duration_s)  # before t0 phase 0 at s = 0: rest at the start
        conditions, d, v, a = [], [], [], []
        for k in range(N_PHASES):
            s = tau - self._t_start[k]
            pk, vk, ak, jk = self._p0[k], self._v0[k], self._a0[k], self.phase_jerks_m_per_s3[k]
            conditions.append(tau < self._t_start[k] + self.phase_durations_s[k])
            d.append(pk + s * (vk + s * (0.5 * ak + s * (jk / 6.0))))
            v.append(vk + s * (ak + s * (0.5 * jk)))
            a.append(ak + s * jk)
        # from the end on: exactly at the target, at rest
        return (
            select(conditions, d, self.distance_m),
            select(conditions, v, 0.0),
            select(conditions, a, 0.0),
        )


def _ruckig_profile(start_m: float, distance_m: float, limits: JerkLimits):
    """ruckig's one-DoF profile (phase table) of the rest-to-rest move; ValueError if it fails."""
    forward = distance_m > 0.0
    otg, inp, out = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [start_m], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [start_m + distance_m], [0.0], [0.0]
    inp.max_velocity = [limits.v_max_m_per_s]
    inp.max_jerk = [limits.j_max_m_per_s3]
    # ruckig's acceleration limits are by sign; speeding up is + for a move forward, - for one back
    a_up, a_brake = limits.a_max_m_per_s2, limits.a_brake_max_m_per_s2
    inp.max_acceleration = [a_up if forward else a_brake]
    inp.min_acceleration = [-(a_brake if forward else a_up)]
    try:
        result = otg.calculate(inp, out)
    except RuntimeError as e:  # ruckig.RuckigError
        raise ValueError(f"ruckig refused the move: {str(e).strip()}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"ruckig could not compute the move: {result}")
    profile = out.profiles[0][0]
    if profile.brake.duration != 0.0:  # only for a start outside the limits: never from rest
        raise ValueError("ruckig returned a braking pre-profile for a move from rest")
    return profile


def time_optimal(
    start_m: float, target_m: float, limits: JerkLimits, t0_s: float = 0.0, name: str = ""
) -> JerkLimitedTrajectory:
    """The time-optimal jerk-limited move from start_m to target_m (m) under ``limits``, from t0_s (s)."""
    for label, x in (("start_m", start_m), ("target_m", target_m)):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{label} must be a finite number of metres, got {x!r}")
    return JerkLimitedTrajectory(
        distance_m=float(target_m) - float(start_m),
        start_m=float(start_m),
        limits=limits,
        t0_s=t0_s,
        name=name,
    )


# --------------------------------------------------------------------------------------------
# Move files
# --------------------------------------------------------------------------------------------


def move_to_dict(traj: JerkLimitedTrajectory, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The move file's content: format, start, target, limits, ruckig version and duration (SI).

    extra: further tables to keep beside (e.g. how the move was found); they are not read back.
    """
    d: dict[str, Any] = {
        "format": MOVE_FORMAT,
        "move": {"start_m": traj.start_m, "target_m": traj.end_m},
        "limits": traj.limits.to_dict(),
        "ruckig": {"version": ruckig_version(), "duration_s": traj.duration_s},
    }
    if extra:
        clash = set(extra) & set(d)
        if clash:
            raise ValueError(f"extra tables may not replace {sorted(clash)}")
        d.update(extra)
    return d


def save_move(
    path: Path | str, traj: JerkLimitedTrajectory, extra: dict[str, Any] | None = None, comment: str = ""
) -> Path:
    """Write ``traj`` as a TOML move file (floats written exactly, atomically), ``comment`` as its
    first lines; return the path."""
    return write_toml(Path(path), move_to_dict(traj, extra), header=comment)


def load_move(path: Path | str, t0_s: float = 0.0, name: str = "") -> JerkLimitedTrajectory:
    """The move of a move file, starting at t0_s (s). ConfigError (a ValueError) naming the file
    and the problem if it is not a move file, a key is missing or wrong, or the installed ruckig
    computes another duration."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not a TOML move file ({e})") from None
    if data.get("format") != MOVE_FORMAT:
        raise ConfigError(f"{path}: not a move file (format = {data.get('format')!r}, want {MOVE_FORMAT!r})")
    try:
        move, lim, rk = data["move"], data["limits"], data["ruckig"]
        limits = JerkLimits(
            v_max_m_per_s=lim["v_max_m_per_s"],
            a_max_m_per_s2=lim["a_max_m_per_s2"],
            j_max_m_per_s3=lim["j_max_m_per_s3"],
            a_brake_max_m_per_s2=lim.get("a_brake_max_m_per_s2"),
        )
        start, target, made_by = move["start_m"], move["target_m"], rk["version"]
        duration = float(rk["duration_s"])
        traj = time_optimal(start, target, limits, t0_s=t0_s, name=name)
    except KeyError as e:
        raise ConfigError(f"{path}: missing key {e}") from None
    except TypeError as e:  # e.g. `move = 5`: a table that is not a table
        raise ConfigError(f"{path}: a move file's table or value of the wrong type ({e})") from None
    except ValueError as e:
        raise ConfigError(f"{path}: {e}") from None
    if not abs(traj.duration_s - duration) <= DURATION_MATCH_S:
        raise ConfigError(
            f"{path}: ruckig {ruckig_version()} computes a {traj.duration_s!r} s move, the file "
            f"(ruckig {made_by}) says {duration!r} s"
        )
    return traj


def check_move_fits_rig(traj: JerkLimitedTrajectory, params: RigParams) -> None:
    """Refuse (ConfigError, one line: the key, its value, the allowed range) a move the rig cannot
    drive: a peak speed of the reference at or above the interferometer's lock limit
    (sensor.v_max_m_per_s), a peak coarse force m_c |r''| + friction.max_N above the motor's cap
    (coarse.F_max_N; friction counted against the motor while braking too, the safe side), or a
    start or target off the rail (friction.rail_min_m .. rail_max_m).

    The peaks are those the move reaches (``v_max_m_per_s``, ``peak_accelerations_m_per_s2``): a
    limit a short or soft move never reaches demands nothing of the rig.
    """
    lim, v_lock = traj.limits, params.sensor.v_max_m_per_s
    if not traj.v_max_m_per_s < v_lock:
        raise ConfigError(
            f"limits.v_max_m_per_s = {lim.v_max_m_per_s!r} m/s (the move reaches {traj.v_max_m_per_s:.6g}): "
            f"allowed < sensor.v_max_m_per_s = {v_lock:g} m/s (the interferometer's lock limit)"
        )
    m_c, friction_N, F_max = params.coarse.m_c_kg, params.friction.max_N, params.coarse.F_max_N
    up, brake = traj.peak_accelerations_m_per_s2
    for key, limit, reached in (
        ("a_max_m_per_s2", lim.a_max_m_per_s2, up),
        ("a_brake_max_m_per_s2", lim.a_brake_max_m_per_s2, brake),
    ):
        force = m_c * reached + friction_N
        if not force <= F_max:
            raise ConfigError(
                f"limits.{key} = {limit!r} m/s^2 (the move reaches {reached:.6g}): peak coarse force "
                f"m_c a + friction.max_N = {force:.6g} N, allowed <= coarse.F_max_N = {F_max:g} N "
                f"(a <= {(F_max - friction_N) / m_c:.6g} m/s^2)"
            )
    lo, hi = params.friction.rail_min_m, params.friction.rail_max_m
    for key, x in (("start_m", traj.start_m), ("target_m", traj.end_m)):
        if not lo <= x <= hi:
            raise ConfigError(
                f"move.{key} = {x!r} m is off the rail: allowed friction.rail_min_m .. rail_max_m = "
                f"{lo:g} .. {hi:g} m"
            )
