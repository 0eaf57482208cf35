"""The safety supervisor's per-tick checks as one numba kernel on two arrays: the one declaration
that :class:`hw.safety.Supervisor` (Python, per call) and the compiled rig loop (hw/rigloop.py,
inlined) both run, so the two cannot drift.

``lim`` (layout :class:`SupLimits`) holds hw.safety.SafetyLimits; ``st`` (:class:`SupState`) the
supervisor's state: armed, the counters, and the last trip (:class:`TripCode` and the values its
message needs, worded by :func:`trip_message`). :func:`filter_command` is Supervisor.filter,
:func:`observe_target` Supervisor.observe_target; both return the TripCode of a trip they made
(NONE: none). No project imports beyond the slot layouts and the protocol's status bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots
from hw.ccall import flush_stale
from hw.protocol import Status


class TripCode(Slots):
    """Why the supervisor tripped (the names of hw.safety.TripReason; NONE: no trip)."""

    NONE = "no trip"
    NOT_FINITE = "a NaN or infinite command"
    LOCK_LOST = "an interferometer lost lock"
    STROKE = "|x_f - x_c| beyond stroke - margin, or the end-stop switch"
    SATURATION = "coarse force at its limit for too long"
    STUCK_SENSOR = "x_f frozen while u_f swings"
    DEADLINE = "missed command deadlines, or the target's watchdog fired"
    BAD_FRAME = "a malformed frame (either direction)"
    SEQUENCE = "a duplicated, out-of-order or lost frame; a stale measurement"
    LINK_LOST = "no frame from the target within the timeout"
    TARGET_FAULT = "the target's amplifier fault, or it disarmed on its own"


# plain ints in the kernels (an IntEnum member does not store into a float array)
(C_NONE, C_NOT_FINITE, C_LOCK_LOST, C_STROKE, C_SATURATION, C_STUCK_SENSOR, C_DEADLINE, C_BAD_FRAME,
 C_SEQUENCE, C_LINK_LOST, C_TARGET_FAULT) = (int(c) for c in TripCode)


class SupLimits(Slots):
    """``lim``: what the supervisor enforces (hw.safety.SafetyLimits), V, m, ticks."""

    U_F_MAX = "fine clamp, V"
    U_C_MAX = "coarse clamp (the force limit in volts), V"
    STROKE_LIMIT = "|x_f - x_c| beyond this trips, m"
    SATURATION_TICKS = "consecutive ticks at the coarse limit tolerated"
    MAX_MISSED_RUN = "consecutive missed deadlines tolerated"
    STUCK_TICKS = "ticks of an unchanged x_f tolerated while u_f swings"
    STUCK_DU = "u_f span that makes an unchanged x_f stuck, V"


class SupState(Slots):
    """``st``: the supervisor's state (float64; flags 0/1)."""

    ARMED = "commands pass (clamped)"
    TARGET_ARMED = "the target has reported ARMED since the last arm"
    SAT = "consecutive ticks with the coarse command at its limit"
    SAME = "consecutive ticks of an unchanged x_f"
    X_LAST = "the last changed x_f, m (NaN after arm)"
    U_MIN = "smallest u_f while x_f stayed unchanged, V"
    U_MAX = "largest u_f while x_f stayed unchanged, V"
    TRIP = "TripCode of the last trip (NONE: none since the state was made)"
    TRIP_TICK = "tick of the last trip"
    TRIP_A = "first value for the trip's message"
    TRIP_B = "second value for the trip's message"
    TRIP_C = "third value for the trip's message"


def limits_array(limits) -> np.ndarray:
    """``lim`` of a hw.safety.SafetyLimits."""
    lim = np.zeros(len(SupLimits))
    lim[SupLimits.U_F_MAX], lim[SupLimits.U_C_MAX] = limits.u_f_max_V, limits.u_c_max_V
    lim[SupLimits.STROKE_LIMIT] = limits.stroke_limit_m
    lim[SupLimits.SATURATION_TICKS] = limits.saturation_ticks
    lim[SupLimits.MAX_MISSED_RUN] = limits.max_missed_run
    lim[SupLimits.STUCK_TICKS], lim[SupLimits.STUCK_DU] = limits.stuck_ticks, limits.stuck_du_V
    return lim


def limits_array_zero() -> np.ndarray:
    """A ``lim`` of zeros (for a dry run of a kernel)."""
    return np.zeros(len(SupLimits))


def new_state() -> np.ndarray:
    """A disarmed supervisor's ``st``."""
    st = np.zeros(len(SupState))
    clear_counters(st)
    return st


@njit(nogil=True, cache=True)
def clear_counters(st):
    """What :meth:`hw.safety.Supervisor.arm` starts from."""
    st[SupState.SAT] = 0.0
    st[SupState.SAME] = 0.0
    st[SupState.X_LAST] = np.nan
    st[SupState.U_MIN] = 0.0
    st[SupState.U_MAX] = 0.0
    st[SupState.TARGET_ARMED] = 0.0


@njit(nogil=True, cache=True)
def trip(st, code, tick, a, b, c):
    """Record a trip (disarms); returns ``code``."""
    st[SupState.ARMED] = 0.0
    st[SupState.TRIP] = code
    st[SupState.TRIP_TICK] = tick
    st[SupState.TRIP_A] = a
    st[SupState.TRIP_B] = b
    st[SupState.TRIP_C] = c
    return code


@njit(nogil=True, cache=True)
def filter_command(lim, st, tick, meas_tick, x_f, x_c, lock_f, lock_c, u_f, u_c):
    """(TripCode, u_f, u_c): the command (V) that may be applied at ``tick`` given y[n] (its tick,
    x_f, x_c in m, lock flags). Disarmed or tripped: exactly (0, 0); a failing check trips and
    returns zeros; else the command clamped. As hw.safety.Supervisor.filter (its docstring)."""
    if st[SupState.ARMED] == 0.0:
        return C_NONE, 0.0, 0.0
    if not (-np.inf < u_f < np.inf and -np.inf < u_c < np.inf):
        return trip(st, C_NOT_FINITE, tick, u_f, u_c, 0.0), 0.0, 0.0
    if meas_tick != tick:
        return trip(st, C_SEQUENCE, tick, meas_tick, 0.0, 0.0), 0.0, 0.0
    if not (lock_f and lock_c):
        return trip(st, C_LOCK_LOST, tick, 1.0 if lock_f else 0.0, 1.0 if lock_c else 0.0, 0.0), 0.0, 0.0
    d = x_f - x_c
    lim_s = lim[SupLimits.STROKE_LIMIT]
    if not -lim_s <= d <= lim_s:  # also catches NaN
        return trip(st, C_STROKE, tick, abs(d), lim_s, 0.0), 0.0, 0.0
    # stuck x_f: the reading has not changed while the fine command kept swinging
    if x_f == st[SupState.X_LAST]:
        st[SupState.SAME] += 1.0
        if u_f < st[SupState.U_MIN]:
            st[SupState.U_MIN] = u_f
        elif u_f > st[SupState.U_MAX]:
            st[SupState.U_MAX] = u_f
        span = st[SupState.U_MAX] - st[SupState.U_MIN]
        if st[SupState.SAME] > lim[SupLimits.STUCK_TICKS] and span > lim[SupLimits.STUCK_DU]:
            return trip(st, C_STUCK_SENSOR, tick, x_f, st[SupState.SAME], span), 0.0, 0.0
    else:
        st[SupState.X_LAST] = x_f
        st[SupState.SAME] = 0.0
        st[SupState.U_MIN] = u_f
        st[SupState.U_MAX] = u_f
    lim_f = lim[SupLimits.U_F_MAX]
    if u_f > lim_f:
        u_f = lim_f
    elif u_f < -lim_f:
        u_f = -lim_f
    lim_c = lim[SupLimits.U_C_MAX]
    if u_c >= lim_c or u_c <= -lim_c:  # at the limit counts: controllers clamp to it themselves
        st[SupState.SAT] += 1.0
        if st[SupState.SAT] > lim[SupLimits.SATURATION_TICKS]:
            return trip(st, C_SATURATION, tick, lim_c, st[SupState.SAT], 0.0), 0.0, 0.0
        u_c = lim_c if u_c > 0 else -lim_c
    else:
        st[SupState.SAT] = 0.0
    return C_NONE, u_f, u_c


_ST_AMP, _ST_STROKE = int(Status.AMP_FAULT), int(Status.STROKE_SWITCH)
_ST_WATCHDOG, _ST_ARMED = int(Status.WATCHDOG), int(Status.ARMED)
#: TRIP_A of a TARGET_FAULT / DEADLINE / STROKE trip by observe_target: which report it was
OBS_AMP, OBS_SWITCH, OBS_WATCHDOG, OBS_MISSED, OBS_SELF_DISARM = 1.0, 2.0, 3.0, 4.0, 5.0


@njit(nogil=True, cache=True)
def observe_target(lim, st, tick, status, missed_run):
    """Check what a hardware target reports with y[n] (hw.protocol.Status bits, consecutive missed
    commands); only while armed. Returns the TripCode (NONE: no trip). As
    hw.safety.Supervisor.observe_target."""
    if st[SupState.ARMED] == 0.0:
        return C_NONE
    if status & _ST_AMP:
        return trip(st, C_TARGET_FAULT, tick, OBS_AMP, 0.0, 0.0)
    if status & _ST_STROKE:
        return trip(st, C_STROKE, tick, -1.0, OBS_SWITCH, 0.0)
    if status & _ST_WATCHDOG:
        return trip(st, C_DEADLINE, tick, OBS_WATCHDOG, 0.0, 0.0)
    if missed_run > lim[SupLimits.MAX_MISSED_RUN]:
        return trip(st, C_DEADLINE, tick, OBS_MISSED, missed_run, lim[SupLimits.MAX_MISSED_RUN])
    if status & _ST_ARMED:
        st[SupState.TARGET_ARMED] = 1.0
    elif st[SupState.TARGET_ARMED] != 0.0:
        return trip(st, C_TARGET_FAULT, tick, OBS_SELF_DISARM, 0.0, 0.0)
    return C_NONE


#: the files these kernels compile in (numba's cache watches only this one)
INLINED_SOURCES = ("../hw/supervise.py", "../hw/protocol.py", "kernels/slots.py")
flush_if_stale([clear_counters, trip, filter_command, observe_target], INLINED_SOURCES,
               "supervise.inlined.sha256")


def trip_message(st: np.ndarray) -> str:
    """The message of the trip recorded in ``st`` (made by the kernels above)."""
    code = TripCode(int(st[SupState.TRIP]))
    a, b, c = (float(st[s]) for s in (SupState.TRIP_A, SupState.TRIP_B, SupState.TRIP_C))
    tick = int(st[SupState.TRIP_TICK])
    if code is TripCode.NOT_FINITE:
        return f"command u_f = {a!r} V, u_c = {b!r} V"
    if code is TripCode.SEQUENCE:
        return f"measurement is for tick {int(a)}, command for {tick}"
    if code is TripCode.LOCK_LOST:
        return f"interferometer lock lost (x_f lock {bool(a)}, x_c lock {bool(b)})"
    if code is TripCode.STROKE:
        if b == OBS_SWITCH and a == -1.0:
            return "the target's end-stop switch is closed"
        return f"|x_f - x_c| = {a:.6g} m beyond {b:.6g} m"
    if code is TripCode.STUCK_SENSOR:
        return f"x_f = {a:.6g} m unchanged for {int(b)} ticks while u_f spanned {c:.3g} V"
    if code is TripCode.SATURATION:
        return f"coarse command at +-{a:.4g} V (force limit) for {int(b)} ticks"
    if code is TripCode.TARGET_FAULT:
        return ("the target reports an amplifier fault" if a == OBS_AMP else "the target disarmed itself")
    if code is TripCode.DEADLINE:
        if a == OBS_WATCHDOG:
            return "the target zeroed its outputs after missed commands"
        return f"{int(b)} consecutive commands missed their deadline (limit {int(c)})"
    raise ValueError(f"no message for a trip coded {code.name} (made outside the kernels)")



flush_stale(vars(), "supervise.inlined.sha256")  # the cached kernels match the sources they compile in
