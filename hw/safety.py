"""The safety supervisor: sits between any controller and any rig, independent of both.

* **Arming**: nothing moves unless armed; disarmed or tripped, the output is exactly (0.0, 0.0) V.
* **Clamping** to the rig's limits: |u_f| <= fine.u_max_V; |u_c| <= min(coarse.u_max_V,
  coarse.F_max_N / coarse.K_ac_N_per_V) (the servo driver's force limit expressed in volts, (1)).
* **Trips** to zero output, with the reason recorded as a :class:`Trip` (reason, tick, message):
  non-finite commands, lock loss, fine stroke |x_f - x_c| beyond stroke - margin (evaluation
  interferometer), coarse force saturation for longer than a time, a stuck x_f reading while the
  fine command swings, missed deadlines and the target's own alarms (:meth:`Supervisor.observe_target`),
  malformed / out-of-sequence frames and a lost link (:class:`RigFault` from the driver, through
  :meth:`Supervisor.fault`). A trip holds until :meth:`Supervisor.arm` is called explicitly.

:class:`SupervisedRig` wraps a rig (the MuJoCo plant, :class:`hw.driver.UdpRig`, ...) so that the
loop and the controllers run unchanged. ``filter`` is scalar Python with no allocation beyond
its result tuple (~1 us; see benchmarks/bench_hw.py).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

from dsa_mj.loop.signals import COARSE_SATURATION_S
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, ParametrisedRig, Rig, RigStopped
from hw.protocol import DEFAULT_MISS_LIMIT, Status

# ---- supervisor defaults: design choices of this module (not paper values), in one place ------
#: trip when |x_f - x_c| exceeds this fraction of the fine stroke below the end stop: 0.1 mm
#: before the +-1 mm stop, ~0.3 ms of travel at the paper's 0.33 m/s (Sec. 5.3)
STROKE_MARGIN_FRACTION = 0.1
#: coarse force commanded at (or beyond) +-F_max for longer than this trips (s): the same bound
#: as the loop's own stop (dsa_mj.loop.signals). Tr1 needs ~30 N to accelerate 8.5 kg at 3.3 m/s^2 plus
#: <= 40 N of friction: far below F_max = 250 N (Sec. 2).
SATURATION_TIME_S = COARSE_SATURATION_S
#: consecutive missed commands that trip (5); a quarter of the target's watchdog limit, so that
#: the host names the reason before the target zeroes its outputs on its own
MAX_MISSED_RUN = DEFAULT_MISS_LIMIT // 4
#: x_f reading unchanged for this long (s) while u_f swings by more than STUCK_DU_V trips.
#: 0.5 V held for 1 ms moves the 0.7 g mover K_af*0.5/m_f*(1 ms)^2/2 ~ 9 um: ~7000 counts.
STUCK_TIME_S = 2e-3
STUCK_DU_V = 0.5

_INF = math.inf
_ST_AMP = int(Status.AMP_FAULT)
_ST_STROKE = int(Status.STROKE_SWITCH)
_ST_WATCHDOG = int(Status.WATCHDOG)
_ST_ARMED = int(Status.ARMED)


class TripReason(enum.Enum):
    """Why the supervisor zeroed the outputs."""

    NOT_FINITE = "not_finite"  #: a NaN or infinite command
    LOCK_LOST = "lock_lost"  #: an interferometer lost lock
    STROKE = "stroke"  #: |x_f - x_c| beyond stroke - margin, or the end-stop switch
    SATURATION = "saturation"  #: coarse force at its limit for too long
    STUCK_SENSOR = "stuck_sensor"  #: x_f frozen while u_f swings
    DEADLINE = "deadline"  #: missed command deadlines, or the target's watchdog fired
    BAD_FRAME = "bad_frame"  #: a malformed frame (either direction)
    SEQUENCE = "sequence"  #: a duplicated, out-of-order or lost frame; a stale measurement
    LINK_LOST = "link_lost"  #: no frame from the target within the timeout
    TARGET_FAULT = "target_fault"  #: the target's amplifier fault, or it disarmed on its own


@dataclass(frozen=True)
class Trip:
    """A recorded trip: reason, the tick n at which it happened, and what was seen."""

    reason: TripReason
    tick: int
    message: str

    def __str__(self) -> str:
        return f"{self.reason.value} at tick {self.tick}: {self.message}"


class RigFault(RuntimeError):
    """Raised by a rig (the UDP driver) for a fault the supervisor must know of."""

    def __init__(self, reason: TripReason, tick: int, message: str):
        super().__init__(message)
        self.reason = reason
        self.tick = tick


class TripError(RigStopped):
    """The supervisor tripped; ``trip`` says why. Raised by :class:`SupervisedRig`."""

    def __init__(self, trip: Trip):
        super().__init__(f"safety trip: {trip}")
        self.trip = trip


@dataclass(frozen=True)
class SafetyLimits:
    """What the supervisor enforces. Volts, metres, ticks.

    u_f_max_V, u_c_max_V: clamp limits. stroke_m, stroke_margin_m: trip when |x_f - x_c| >
    stroke_m - stroke_margin_m. saturation_ticks: consecutive ticks of |u_c| > u_c_max tolerated.
    max_missed_run: consecutive missed deadlines tolerated. stuck_ticks, stuck_du_V: an x_f
    reading unchanged for more than stuck_ticks while u_f spans more than stuck_du_V trips.
    """

    u_f_max_V: float
    u_c_max_V: float
    stroke_m: float
    stroke_margin_m: float
    saturation_ticks: int
    max_missed_run: int
    stuck_ticks: int
    stuck_du_V: float

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"SafetyLimits.{f.name} = {v!r} is not a finite number")
            if f.type in ("int", int) and v != int(v):
                raise ValueError(f"SafetyLimits.{f.name} = {v!r} must be an integer")
        for name in ("u_f_max_V", "u_c_max_V", "stroke_m", "stuck_du_V"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SafetyLimits.{name} = {getattr(self, name)!r} must be > 0")
        for name in ("saturation_ticks", "max_missed_run", "stuck_ticks"):
            if getattr(self, name) < 0:
                raise ValueError(f"SafetyLimits.{name} = {getattr(self, name)!r} must be >= 0")
        if not 0 <= self.stroke_margin_m < self.stroke_m:
            raise ValueError(f"SafetyLimits.stroke_margin_m = {self.stroke_margin_m!r} m must be in "
                             f"[0, stroke_m = {self.stroke_m!r} m)")

    @property
    def stroke_limit_m(self) -> float:
        """|x_f - x_c| beyond this trips, m."""
        return self.stroke_m - self.stroke_margin_m

    @classmethod
    def from_rig(cls, rig: RigParams | None = None, *, stroke_margin_m: float | None = None,
                 saturation_s: float = SATURATION_TIME_S, max_missed_run: int = MAX_MISSED_RUN,
                 stuck_s: float = STUCK_TIME_S, stuck_du_V: float = STUCK_DU_V) -> SafetyLimits:
        """Limits of the rig ``rig`` (default: models/dsa.xml); times in s become ticks at fs."""
        rig = rig or RigParams.default()
        f, c = rig.fine, rig.coarse
        for name, v in (("saturation_s", saturation_s), ("stuck_s", stuck_s)):
            if not 0 <= v < _INF:
                raise ValueError(f"{name} = {v!r} s must be a non-negative number")
        return cls(
            u_f_max_V=f.u_max_V,
            u_c_max_V=min(c.u_max_V, c.F_max_N / c.K_ac_N_per_V),  # (1) F_c = K_ac u_c
            stroke_m=f.stroke_m,
            stroke_margin_m=(STROKE_MARGIN_FRACTION * f.stroke_m if stroke_margin_m is None
                             else stroke_margin_m),
            saturation_ticks=round(saturation_s * rig.fs_hz),
            max_missed_run=max_missed_run,
            stuck_ticks=round(stuck_s * rig.fs_hz),
            stuck_du_V=stuck_du_V,
        )


class Supervisor:
    """Arming, clamping and trips (see the module docstring). Per tick, call :meth:`filter`.

    ``sup.armed``: outputs may be non-zero. ``sup.tripped``/``sup.trip``: the latest trip since the
    last :meth:`arm` (None if none). ``sup.trips``: every trip so far.
    """

    __slots__ = ("_armed", "_lim_c", "_lim_f", "_max_missed", "_same", "_sat", "_sat_ticks", "_stroke",
                 "_stuck_du", "_stuck_ticks", "_target_armed", "_umax", "_umin", "_x_last",
                 "disarm_reason", "limits", "trip", "trips")

    def __init__(self, limits: SafetyLimits | None = None):
        self.limits = limits or SafetyLimits.from_rig()
        lim = self.limits
        self._lim_f, self._lim_c = lim.u_f_max_V, lim.u_c_max_V
        self._stroke = lim.stroke_limit_m
        self._sat_ticks, self._max_missed = lim.saturation_ticks, lim.max_missed_run
        self._stuck_ticks, self._stuck_du = lim.stuck_ticks, lim.stuck_du_V
        self._armed = False
        self.trip: Trip | None = None
        self.trips: list[Trip] = []
        self.disarm_reason: str | None = "not armed yet"
        self._clear_counters()

    def _clear_counters(self) -> None:
        self._sat = 0
        self._same = 0
        self._x_last = math.nan
        self._umin = self._umax = 0.0
        self._target_armed = False

    # -- state -----------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        """True while commands pass (clamped)."""
        return self._armed

    @property
    def tripped(self) -> bool:
        """True after a trip, until :meth:`arm`."""
        return self.trip is not None

    def arm(self) -> None:
        """Let commands through from the next :meth:`filter` on; clears a trip (kept in ``trips``)."""
        self.trip = None
        self.disarm_reason = None
        self._clear_counters()
        self._armed = True

    def disarm(self, reason: str = "operator") -> None:
        """Zero the outputs from now on, without a fault; ``reason`` is kept in ``disarm_reason``."""
        self._armed = False
        self.disarm_reason = reason

    def fault(self, reason: TripReason, tick: int, message: str) -> None:
        """Trip from outside (the driver's :class:`RigFault`, a loop's own deadline check)."""
        self._trip(reason, tick, message)

    def _trip(self, reason: TripReason, tick: int, message: str) -> None:
        t = Trip(reason, tick, message)
        self.trips.append(t)
        if self.trip is None:  # the first cause is what the operator needs
            self.trip = t
        self._armed = False
        self.disarm_reason = f"trip: {t}"

    # -- per tick --------------------------------------------------------------------------
    def filter(self, tick: int, meas: Measurement, u_f: float, u_c: float) -> tuple[float, float]:
        """The command (V) that may be applied for tick n, given y[n] = ``meas``.

        Disarmed or tripped: exactly (0.0, 0.0). Otherwise every check runs, a failing one trips
        (and returns zeros), and the command comes back clamped to the limits.
        """
        if not self._armed:
            return 0.0, 0.0
        if not (-_INF < u_f < _INF and -_INF < u_c < _INF):
            self._trip(TripReason.NOT_FINITE, tick, f"command u_f = {u_f!r} V, u_c = {u_c!r} V")
            return 0.0, 0.0
        if meas.tick != tick:
            self._trip(TripReason.SEQUENCE, tick, f"measurement is for tick {meas.tick}, command for {tick}")
            return 0.0, 0.0
        if not (meas.lock_f and meas.lock_c):
            self._trip(TripReason.LOCK_LOST, tick,
                       f"interferometer lock lost (x_f lock {meas.lock_f}, x_c lock {meas.lock_c})")
            return 0.0, 0.0
        x_f = meas.x_f
        d = x_f - meas.x_c
        lim = self._stroke
        if not -lim <= d <= lim:  # also catches NaN
            self._trip(TripReason.STROKE, tick, f"|x_f - x_c| = {abs(d):.6g} m beyond {lim:.6g} m")
            return 0.0, 0.0
        # stuck x_f: the reading has not changed while the fine command kept swinging
        if x_f == self._x_last:
            self._same += 1
            if u_f < self._umin:
                self._umin = u_f
            elif u_f > self._umax:
                self._umax = u_f
            if self._same > self._stuck_ticks and self._umax - self._umin > self._stuck_du:
                self._trip(TripReason.STUCK_SENSOR, tick,
                           f"x_f = {x_f:.6g} m unchanged for {self._same} ticks while u_f spanned "
                           f"{self._umax - self._umin:.3g} V")
                return 0.0, 0.0
        else:
            self._x_last = x_f
            self._same = 0
            self._umin = self._umax = u_f
        lim = self._lim_f
        if u_f > lim:
            u_f = lim
        elif u_f < -lim:
            u_f = -lim
        lim = self._lim_c
        if u_c >= lim or u_c <= -lim:  # at the limit counts: controllers clamp to it themselves
            self._sat += 1
            if self._sat > self._sat_ticks:
                self._trip(TripReason.SATURATION, tick,
                           f"coarse command at +-{lim:.4g} V (force limit) for {self._sat} ticks")
                return 0.0, 0.0
            u_c = lim if u_c > 0 else -lim
        else:
            self._sat = 0
        return u_f, u_c

    def observe_target(self, tick: int, status: int, missed_run: int) -> None:
        """Check what a hardware target reports with y[n]: :class:`hw.protocol.Status` bits and its
        count of consecutive missed commands. Only while armed (disarmed, nothing can move)."""
        if not self._armed:
            return
        if status & _ST_AMP:
            self._trip(TripReason.TARGET_FAULT, tick, "the target reports an amplifier fault")
        elif status & _ST_STROKE:
            self._trip(TripReason.STROKE, tick, "the target's end-stop switch is closed")
        elif status & _ST_WATCHDOG:
            self._trip(TripReason.DEADLINE, tick, "the target zeroed its outputs after missed commands")
        elif missed_run > self._max_missed:
            self._trip(TripReason.DEADLINE, tick,
                       f"{missed_run} consecutive commands missed their deadline (limit {self._max_missed})")
        elif status & _ST_ARMED:
            self._target_armed = True
        elif self._target_armed:
            self._trip(TripReason.TARGET_FAULT, tick, "the target disarmed itself")


@runtime_checkable
class TargetRig(Rig, Protocol):
    """A rig with a target that arms, reports and can be zeroed at once (:class:`hw.driver.UdpRig`).

    After each ``step``: ``status`` (:class:`hw.protocol.Status` bits of y[n]) and ``missed_run``
    (the target's consecutive missed commands). ``arm``/``disarm`` take effect with the next step;
    ``zero_outputs`` asks for 0 V now, outside the tick sequence (best effort: False if not sent).
    """

    status: int
    missed_run: int

    def arm(self) -> None: ...

    def disarm(self) -> None: ...

    def zero_outputs(self) -> bool: ...


class SupervisedRig:
    """``inner`` behind a :class:`Supervisor`: a Rig the loop uses unchanged (hardware mode).

    Each ``step`` filters the command against y[n]; a tripped supervisor sends 0 V (and tells a
    hardware rig to disarm) and, with ``raise_on_trip`` (default), raises :class:`TripError`
    after that zero command went out. A :class:`RigFault` from ``inner`` trips the supervisor,
    asks the rig to zero its outputs and raises :class:`TripError`.

    What it uses of ``inner`` beyond :class:`dsa_mj.rig.Rig` is explicit: a :class:`TargetRig`
    (the UDP driver) has its target's reports checked every tick and is armed, disarmed and zeroed
    with the supervisor; a :class:`dsa_mj.rig.ParametrisedRig` gives the limits (else
    RigParams.default()). Other attributes (``truth``, ``stats``, ...) are those of ``inner``, so
    a supervised rig offers what ``inner`` offers (the ground truth of a simulated rig, say); it is
    never run by the compiled loop (dsa_mj.loop.compiled), which drives only a Plant itself.
    """

    def __init__(self, inner: Rig, supervisor: Supervisor | None = None, *, raise_on_trip: bool = True):
        self.inner = inner
        params = inner.params if isinstance(inner, ParametrisedRig) else None
        self.params: RigParams = params or RigParams.default()
        self.supervisor = supervisor or Supervisor(SafetyLimits.from_rig(self.params))
        self.raise_on_trip = raise_on_trip
        self.fs = inner.fs
        self._target: TargetRig | None = inner if isinstance(inner, TargetRig) else None
        self._inner_armed = False
        self._meas: Measurement | None = None
        self.tick = 0

    def __getattr__(self, name: str):
        inner = self.__dict__.get("inner")
        if inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    # -- arming ----------------------------------------------------------------------------
    def arm(self) -> None:
        """Arm the supervisor and (if it has the notion) the rig's target. After :meth:`reset`."""
        if self._meas is None:
            raise RuntimeError("SupervisedRig.arm() before reset(): reset disarms")
        if self._target is not None:
            self._target.arm()
            self._inner_armed = True
        self.supervisor.arm()

    def disarm(self, reason: str = "operator") -> None:
        """Zero the outputs from the next step on."""
        self.supervisor.disarm(reason)
        self._disarm_inner()

    def disarm_now(self, reason: str = "end of run") -> None:
        """Disarm and zero the target's outputs at once (a DISARM outside the tick sequence)."""
        self.supervisor.disarm(reason)
        self._zero_inner_now()

    def _disarm_inner(self) -> None:
        if self._inner_armed:
            if self._target is not None:
                self._target.disarm()
            self._inner_armed = False

    def _zero_inner_now(self) -> None:
        if self._target is not None:
            try:
                self._target.zero_outputs()
            except OSError:  # the link is gone: the target's own watchdog zeroes its outputs
                pass
        self._inner_armed = False

    # -- Rig interface ---------------------------------------------------------------------
    def reset(self, x_c0: float = 0.0) -> Measurement:
        """Disarm, reset the rig, return y[0]. A trip stays recorded until :meth:`arm`."""
        self.supervisor.disarm("reset")
        self._disarm_inner()
        self._meas = self.inner.reset(x_c0)
        self.tick = 0
        return self._meas

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply the supervised u[n] (V) and return y[n+1]."""
        meas = self._meas
        if meas is None:
            raise RuntimeError("SupervisedRig.step() before reset()")
        sup, n = self.supervisor, self.tick
        target = self._target
        if target is not None:
            sup.observe_target(n, target.status, target.missed_run)
        u_f, u_c = sup.filter(n, meas, u_f, u_c)
        if self._inner_armed and not sup.armed:
            self._disarm_inner()  # the DISARM flag goes out with this (zero) command
        try:
            meas = self.inner.step(u_f, u_c)
        except RigFault as e:
            sup.fault(e.reason, e.tick, str(e))
            self._zero_inner_now()
            raise TripError(sup.trip) from e
        self._meas = meas
        self.tick = meas.tick
        if meas.tick != n + 1 and sup.armed:  # a non-strict rig skipped (or repeated) ticks
            sup.fault(TripReason.SEQUENCE, meas.tick, f"the rig went from tick {n} to tick {meas.tick}")
        if self.raise_on_trip and sup.trip is not None:
            raise TripError(sup.trip)
        return meas

    def rehome(self) -> None:
        """Re-establish interferometer lock (does not re-arm)."""
        self.inner.rehome()

    def close(self) -> None:
        """Disarm and release the rig."""
        self.supervisor.disarm("close")
        self.inner.close()
