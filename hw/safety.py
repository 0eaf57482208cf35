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
loop and the controllers run unchanged. The checks themselves are numba kernels on two arrays
(hw/supervise.py), the one declaration that both :meth:`Supervisor.filter` (a few us a call from
Python: the dispatcher's cost, see benchmarks/bench_hw.py) and the compiled rig loop
(hw/rigloop.py, inlined: tens of ns) run. Around :class:`hw.driver.UdpRig`, a SupervisedRig runs a
whole run of the loop compiled itself (:meth:`SupervisedRig.run_compiled`, dsa_mj.rig.CompiledLoopRig).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.loop.signals import COARSE_SATURATION_S, LoopJob, StopReason
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, ParametrisedRig, Rig, RigStopped
from hw import rigloop, supervise
from hw.protocol import DEFAULT_MISS_LIMIT, Mode

if TYPE_CHECKING:
    from dsa_mj.control.kernel import ControllerKernel
    from hw.realtime import Scheduling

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

    The checks are the numba kernels of :mod:`hw.supervise` on two arrays, ``lim`` and ``state``
    (layouts SupLimits, SupState): the compiled rig loop (hw/rigloop.py) runs the same kernels on
    the same arrays, and :meth:`absorb_trip` turns a trip it recorded into a :class:`Trip`.
    """

    __slots__ = ("disarm_reason", "lim", "limits", "state", "trip", "trips")

    def __init__(self, limits: SafetyLimits | None = None):
        self.limits = limits or SafetyLimits.from_rig()
        self.lim = supervise.limits_array(self.limits)
        self.state = supervise.new_state()
        self.trip: Trip | None = None
        self.trips: list[Trip] = []
        self.disarm_reason: str | None = "not armed yet"

    # -- state -----------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        """True while commands pass (clamped)."""
        return self.state.item(_ARMED) != 0.0

    @property
    def tripped(self) -> bool:
        """True after a trip, until :meth:`arm`."""
        return self.trip is not None

    def arm(self) -> None:
        """Let commands through from the next :meth:`filter` on; clears a trip (kept in ``trips``)."""
        self.trip = None
        self.disarm_reason = None
        supervise.clear_counters(self.state)
        self.state[_ARMED] = 1.0

    def disarm(self, reason: str = "operator") -> None:
        """Zero the outputs from now on, without a fault; ``reason`` is kept in ``disarm_reason``."""
        self.state[_ARMED] = 0.0
        self.disarm_reason = reason

    def fault(self, reason: TripReason, tick: int, message: str) -> None:
        """Trip from outside (the driver's :class:`RigFault`, a loop's own deadline check)."""
        self._record(Trip(reason, tick, message))

    def _record(self, t: Trip) -> None:
        self.trips.append(t)
        if self.trip is None:  # the first cause is what the operator needs
            self.trip = t
        self.state[_ARMED] = 0.0
        self.disarm_reason = f"trip: {t}"

    def absorb_trip(self) -> Trip:
        """Record the trip the kernels wrote into ``state`` (the last one) as a :class:`Trip`."""
        st = self.state
        t = Trip(TripReason[supervise.TripCode(int(st[_TRIP])).name], int(st[_TRIP_TICK]),
                 supervise.trip_message(st))
        self._record(t)
        return t

    # -- per tick --------------------------------------------------------------------------
    def filter(self, tick: int, meas: Measurement, u_f: float, u_c: float) -> tuple[float, float]:
        """The command (V) that may be applied for tick n, given y[n] = ``meas``.

        Disarmed or tripped: exactly (0.0, 0.0). Otherwise every check runs, a failing one trips
        (and returns zeros), and the command comes back clamped to the limits
        (:func:`hw.supervise.filter_command`).
        """
        if self.state.item(_ARMED) == 0.0:
            return 0.0, 0.0
        code, u_f, u_c = _filter(self.lim, self.state, tick, meas.tick, meas.x_f, meas.x_c, meas.lock_f,
                                 meas.lock_c, float(u_f), float(u_c))
        if code:
            self.absorb_trip()
        return u_f, u_c

    def observe_target(self, tick: int, status: int, missed_run: int) -> None:
        """Check what a hardware target reports with y[n]: :class:`hw.protocol.Status` bits and its
        count of consecutive missed commands. Only while armed (disarmed, nothing can move)
        (:func:`hw.supervise.observe_target`)."""
        if self.state.item(_ARMED) == 0.0:
            return
        if _observe(self.lim, self.state, tick, status, missed_run):
            self.absorb_trip()


_filter, _observe = supervise.filter_command, supervise.observe_target
_ARMED, _TRIP, _TRIP_TICK = (int(s) for s in (supervise.SupState.ARMED, supervise.SupState.TRIP,
                                              supervise.SupState.TRIP_TICK))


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


@runtime_checkable
class CompiledTarget(TargetRig, Protocol):
    """A target whose link the compiled rig loop drives (:class:`hw.driver.UdpRig`): its state as
    the loop's arrays, taken back afterwards, and its words for a link fault (hw/rigloop.py)."""

    def compiled_link(self) -> rigloop.LinkArrays: ...

    def absorb_compiled(self, la: rigloop.LinkArrays) -> None: ...

    def compiled_fault(self, la: rigloop.LinkArrays) -> RigFault: ...

    @property
    def mode(self) -> Mode | None: ...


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
    a supervised rig offers what ``inner`` offers (the ground truth of a simulated rig, say); the
    simulation's compiled loop (dsa_mj.loop.compiled) never runs it (it drives only a Plant itself).

    Around a :class:`CompiledTarget` (the UDP driver), run_loop hands it whole runs
    (:meth:`run_compiled`: hw/rigloop.py, the same rows, trips and words as :meth:`step` tick by
    tick), asking for real-time scheduling (``realtime``, ``cpu``; never against a lock-step
    target) and recording what was granted in ``scheduling``.
    """

    def __init__(self, inner: Rig, supervisor: Supervisor | None = None, *, raise_on_trip: bool = True,
                 realtime: bool = True, cpu: int | None = None):
        self.inner = inner
        #: the compiled loop asks for SCHED_FIFO and mlockall (and the CPU ``cpu``) when permitted
        self.realtime, self.cpu = realtime, cpu
        #: what the OS granted the last compiled run (hw.realtime.Scheduling), None before one
        self.scheduling: Scheduling | None = None
        #: the last compiled run's timing (:meth:`run_compiled`), None before one
        self.timing: dict[str, int] | None = None
        #: None, or int64 (2, ticks) that the compiled loop fills with the CLOCK_MONOTONIC ns at which
        #: y[n] arrived and u[n] left, per tick (benchmarks/bench_hw.py)
        self.tick_times: np.ndarray | None = None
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

    # -- the compiled rig loop (dsa_mj.rig.CompiledLoopRig; hw/rigloop.py) ---------------------
    def compiled_loop_refusal(self, kernel: ControllerKernel) -> str | None:
        """None when the compiled rig loop can run this rig with the controller ``kernel`` (compiling
        the loop, once per process, and running it dry with that step), else why not."""
        if not isinstance(self._target, CompiledTarget):
            return (f"the rig ({type(self).__name__}) is not a dsa_mj.sim.plant.Plant, and the rig it "
                    f"supervises ({type(self.inner).__name__}) has no compiled link (hw.driver.UdpRig has)")
        if not self.raise_on_trip:
            return "raise_on_trip=False goes on after a trip, which only the Python engine does"
        rigloop.compile_kernel()
        rigloop.warm_up(kernel)
        if self.realtime:
            rigloop.lock_memory_once()  # faults every page in: before the reset, not after y[0]
        return None

    def run_compiled(self, job: LoopJob, kernel: ControllerKernel) -> tuple[StopReason, str, int]:
        """Run ``job`` in the compiled rig loop (after reset and arm); (reason, message, ticks) as the
        Python engine returns them with this rig; the supervisor's trips and the link's state as
        if every tick had gone through :meth:`step`."""
        target, sup = self._target, self.supervisor
        if not isinstance(target, CompiledTarget) or self._meas is None:
            raise RuntimeError("SupervisedRig.run_compiled() needs a compiled link (UdpRig), after reset()")
        la = target.compiled_link()
        L, F = rigloop.Link, rigloop.LinkFloat
        la.link[L.INNER_ARMED] = int(self._inner_armed)
        la.flt[F.STROKE], la.flt[F.SAT_LIMIT] = job.limits.stroke_m, job.sat_limit_V
        la.flt[F.SAT_TICKS_MAX] = job.sat_ticks_max
        # a lock-step target waits for every command: nothing to gain, and a busy-polling SCHED_FIFO
        # thread could starve an emulator on the same CPUs
        lockstep = target.mode is Mode.LOCKSTEP
        missed_before = int(la.link[L.MISSED_TOTAL])
        try:
            rr = rigloop.run(job, kernel, la, sup.lim, sup.state, times=self.tick_times,
                             realtime=self.realtime and not lockstep, cpu=self.cpu,
                             why_not_realtime="not asked (lock-step target)" if lockstep else "not asked")
        finally:  # the link's state back into the driver, whatever happened
            target.absorb_compiled(la)
            self.tick = target.tick
            self._inner_armed = bool(la.link[L.INNER_ARMED])
        self.scheduling = rr.scheduling
        C = rigloop.Ctl
        self.timing = {"target_missed": int(la.link[L.MISSED_TOTAL]) - missed_before,
                       "catch_ups": int(rr.ctl[C.CATCH_UPS]), "ticks_never_answered": int(rr.ctl[C.HELD]),
                       "longest_catch_up_ticks": int(rr.ctl[C.MOST_BEHIND])}
        rigloop.note_once(rr.scheduling)
        return self._compiled_stop(job, la, rr)

    def _compiled_stop(self, job: LoopJob, la: rigloop.LinkArrays,
                       rr: rigloop.RigRun) -> tuple[StopReason, str, int]:
        E, n, sup = rigloop.RunEnd, rr.end_tick, self.supervisor
        if rr.end is E.COMPLETED:
            return StopReason.COMPLETED, "", rr.ticks
        simple = {E.INTERRUPTED: StopReason.INTERRUPTED, E.LOCK_LOSS: StopReason.LOCK_LOSS,
                  E.FORCE_SATURATION: StopReason.FORCE_SATURATION, E.END_STOP: StopReason.END_STOP}
        if rr.end in simple:
            return (*job.stop(simple[rr.end], n), rr.ticks)
        if rr.end is E.BAD_INPUT:
            r, r_d, r_dd = (float(a[n]) for a in job.refs)
            error = non_finite_input(n, float(la.flt[rigloop.LinkFloat.X_F]), r, r_d, r_dd)
            return (*job.stop(StopReason.NON_FINITE, n, str(error)), rr.ticks)
        if rr.end is E.BAD_OUTPUT:
            u_f, u_c = (float(la.flt[s]) for s in (rigloop.LinkFloat.STOP_U_F, rigloop.LinkFloat.STOP_U_C))
            return (*job.stop(StopReason.NON_FINITE, n, str(non_finite_command(n, u_f, u_c))), rr.ticks)
        if rr.sup_trips:  # the supervisor's own trip (the first cause)
            sup.absorb_trip()
        if rr.end is E.FAULT:
            fault = self._target.compiled_fault(la)
            sup.fault(fault.reason, fault.tick, str(fault))
        return (*job.stop(StopReason.SUPERVISOR_TRIP, rr.ticks, str(TripError(sup.trip))), rr.ticks)

    def close(self) -> None:
        """Disarm and release the rig."""
        self.supervisor.disarm("close")
        self.inner.close()
