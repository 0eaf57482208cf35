"""The compiled rig loop's view of the UDP link (hw/rigloop.py): UdpRig's state and counters as
arrays the kernel reads and writes (:class:`Link`, :class:`LinkFloat`), what went wrong on it
(:class:`LinkFault`), and :class:`LinkArrays`, which ``UdpRig.compiled_link()`` fills and
``absorb_compiled`` reads back; and the kernels that send a command and take the sensor frames
on it (UdpRig's send, _await_sensor and _drain, compiled).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, types

from dsa_mj.kernels.slots import Slots
from dsa_mj.loop.signals import Signal
from hw import frames_kernel as fk
from hw.ccall import c_function, flush_stale
from hw.protocol import Reject
from hw.realtime import MSG_DONTWAIT, c_recv, c_send, monotonic_ns

RX_BYTES = 2048  #: the receive buffer (as UdpRig's)


class Link(Slots):
    """``link``: UdpRig's state and counters (int64), read and written by the kernel."""

    FD = "the connected socket's file descriptor"
    SESSION = "the session id"
    TICK = "tick of the last accepted sensor frame"
    PENDING = "hw.protocol.CommandFlag bits for the next command"
    INNER_ARMED = "SupervisedRig armed the target (a DISARM goes out when the supervisor disarms)"
    STRICT = "UdpRig.strict: lost, duplicated, late frames fault"
    TIMEOUT_NS = "no frame for this long: link lost, ns"
    STATUS = "Status bits of y[n]"
    MISSED_RUN = "the target's consecutive missed commands"
    MISSED_TOTAL = "the target's missed commands in all"
    TARGET_REJECTED_SEEN = "the target's rejected_total last seen"
    T_RX = "CLOCK_MONOTONIC when y[n] arrived, ns"
    T_TX = "CLOCK_MONOTONIC when u[n] left, ns"
    SENT = "LinkStats.sent"
    RECEIVED = "LinkStats.received"
    BAD_FRAMES = "LinkStats.bad_frames"
    STALE_SESSION = "LinkStats.stale_session"
    DUPLICATES = "LinkStats.duplicates"
    OUT_OF_ORDER = "LinkStats.out_of_order"
    LOST = "LinkStats.lost"
    LATE = "LinkStats.late"
    TARGET_REJECTED = "LinkStats.target_rejected"
    ACCEPTED = "frames the decoder accepted (FrameDecoder.accepted)"
    FAULT = "LinkFault of the fault that ended the run"
    FAULT_TICK = "the RigFault's tick"
    FAULT_A = "first value for its message"
    FAULT_B = "second value for its message"
    RX_LEN = "bytes of the datagram in rx (a malformed one stays there for the message)"
    BEHIND_MAX = "UdpRig.behind_max: ticks the compiled loop may fall behind while armed (0: strict)"


class LinkFault(Slots):
    """What went wrong on the link (``link[FAULT]``); hw.driver.UdpRig words it as its RigFault."""

    NONE = "no fault"
    TIMEOUT = "no frame within the timeout after tick A"
    MALFORMED = "a malformed datagram (in rx, RX_LEN bytes)"
    LOST = "sensor frames A .. B-1 lost (received tick B)"
    DUPLICATE = "a duplicated sensor frame for tick A"
    OUT_OF_ORDER = "an out-of-order sensor frame for tick A after tick B"
    HOST_LATE = "y[A] arrived before the host answered y[B]"
    TARGET_REJECTED = "the target rejected A of our frames"
    SEND_REFUSED = "the command could not be sent (refused)"
    SKIPPED = "a non-strict link went from tick A to tick B while armed (beyond BEHIND_MAX: SEQUENCE)"


class LinkFloat(Slots):
    """``flt``: the float side of the link and the loop's constants."""

    X_F = "y[n]: x_f, m"
    X_C = "y[n]: x_c, m"
    APPLIED_U_F = "the fine DAC output over the last tick, V"
    APPLIED_U_C = "the coarse DAC output over the last tick, V"
    RESOLUTION = "metres per interferometer count"
    V_MAX = "|u| a SENSOR frame may report, V (FrameLimits.voltage_max_V)"
    STROKE = "the loop's end stop: |x_f - x_c| >= this stops, m"
    SAT_LIMIT = "|u_c| at the coarse force limit, V"
    SAT_TICKS_MAX = "ticks the coarse force may sit at its limit"
    STOP_U_F = "u_f of the stopping tick, V"
    STOP_U_C = "u_c of the stopping tick, V"
    BEHIND_U_F = "the fine DAC output over tick n that y[n+1] reported, when the host fell behind after n, V"
    BEHIND_U_C = "the coarse DAC output over tick n that y[n+1] reported, when the host fell behind, V"


# plain ints in the kernels (an IntEnum member does not store into an array)
(F_NONE, F_TIMEOUT, F_MALFORMED, F_LOST, F_DUPLICATE, F_OUT_OF_ORDER, F_HOST_LATE, F_TARGET_REJECTED,
 F_SEND_REFUSED, F_SKIPPED) = (int(f) for f in LinkFault)


@dataclass
class LinkArrays:
    """What the kernel needs of a UdpRig (``UdpRig.compiled_link()`` fills it; ``absorb_compiled``
    reads it back): the arrays above, the decoder's limits, the session key's HMAC midstates
    (hw.frames_kernel.hmac_key) and the buffers."""

    link: np.ndarray
    flt: np.ndarray
    rejects: np.ndarray  #: per hw.protocol.Reject, in its order
    lim_i: np.ndarray
    hk: np.ndarray
    rx: np.ndarray = field(default_factory=lambda: np.zeros(RX_BYTES, dtype=np.uint8))
    tx: np.ndarray = field(default_factory=lambda: np.zeros(fk.COMMAND_SIZE, dtype=np.uint8))

    @classmethod
    def new(cls, *, fd: int, session: int, session_key: bytes, limits) -> LinkArrays:
        """Fresh arrays for the socket ``fd`` and ``session``; limits: hw.protocol.FrameLimits."""
        lim_i, v_max = fk.decode_limits(limits)
        a = cls(link=np.zeros(len(Link), dtype=np.int64), flt=np.zeros(len(LinkFloat)),
                rejects=np.zeros(len(Reject), dtype=np.int64), lim_i=lim_i,
                hk=fk.hmac_key(session_key))
        a.link[Link.FD], a.link[Link.SESSION] = fd, session
        a.flt[LinkFloat.V_MAX] = v_max
        return a

    def fault(self) -> LinkFault:
        return LinkFault(int(self.link[Link.FAULT]))

    def datagram(self) -> bytes:
        """The datagram last received (the malformed one of a MALFORMED fault)."""
        return self.rx[: int(self.link[Link.RX_LEN])].tobytes()


# -- the compiled rig loop's side of the link (hw/rigloop.py): UdpRig's send and receive, compiled ----
c_sched_yield = c_function("sched_yield", types.int32)  #: give the CPU to another thread of the same priority
SPINS_PER_YIELD = 64  #: empty polls of the socket between two sched_yield calls


@njit(nogil=True, cache=True)
def set_fault(link, code, tick, a, b):
    link[Link.FAULT] = code
    link[Link.FAULT_TICK] = tick
    link[Link.FAULT_A] = a
    link[Link.FAULT_B] = b
    return False


@njit(nogil=True, cache=True)
def send_frame(link, tx):
    if c_send(link[Link.FD], tx, fk.COMMAND_SIZE, 0) < 0:
        return False
    link[Link.SENT] += 1
    return True


@njit(nogil=True, cache=True)
def send_command(link, la_tx, la_hk, u_f, u_c, flags, ctx, dig):
    fk.encode_command(la_tx, la_hk, ctx, dig, link[Link.SESSION], link[Link.TICK], u_f, u_c, flags)
    return send_frame(link, la_tx)


@njit(nogil=True, cache=True)
def recv_frame(link, rx, deadline_ns, ts):
    """Bytes of the next datagram in rx, or -1 after ``deadline_ns`` (busy-polled)."""
    spins = 0
    while True:
        n = c_recv(link[Link.FD], rx, rx.size, MSG_DONTWAIT)
        if n >= 0:
            link[Link.RX_LEN] = n
            return n
        if monotonic_ns(ts) > deadline_ns:
            return -1
        spins += 1
        if spins == SPINS_PER_YIELD:
            spins = 0
            c_sched_yield()


@njit(nogil=True, cache=True)
def take_frame(link, rejects, rx, n, lim_i, flt, rx_i, rx_f):
    """1: a sensor frame of this session (in rx_i / rx_f); 0: ignored (another session, an INFO);
    -1: malformed (counted)."""
    code = fk.decode_host(rx, n, lim_i, flt[LinkFloat.V_MAX], rx_i, rx_f)
    if code >= fk.REJECT_BASE:
        link[Link.BAD_FRAMES] += 1
        rejects[code - fk.REJECT_BASE] += 1
        return -1
    link[Link.ACCEPTED] += 1
    link[Link.RECEIVED] += 1
    if rx_i[fk.RxFrame.SESSION] != link[Link.SESSION]:
        link[Link.STALE_SESSION] += 1
        return 0
    return 1 if code == fk.RX_SENSOR else 0


@njit(nogil=True, cache=True)
def sensor_frame(link, rejects, rx, n, lim_i, flt, rx_i, rx_f):
    """:func:`take_frame` under the link's rule for a malformed datagram: 1 a sensor frame of this
    session, 0 none (read on; malformed, not strict), -1 a MALFORMED fault (strict)."""
    got = take_frame(link, rejects, rx, n, lim_i, flt, rx_i, rx_f)
    if got < 0:
        if link[Link.STRICT]:
            set_fault(link, F_MALFORMED, link[Link.TICK], 0, 0)
            return -1
        return 0
    return got


@njit(nogil=True, cache=True)
def accept_frame(link, flt, rx_i, rx_f):
    """y[n] from the decoded sensor frame; False (a TARGET_REJECTED fault, strict) after updating."""
    link[Link.TICK] = rx_i[fk.RxFrame.TICK]
    res = flt[LinkFloat.RESOLUTION]
    flt[LinkFloat.X_F] = rx_i[fk.RxFrame.COUNTS_F] * res
    flt[LinkFloat.X_C] = rx_i[fk.RxFrame.COUNTS_C] * res
    link[Link.STATUS] = rx_i[fk.RxFrame.STATUS]
    link[Link.MISSED_RUN] = rx_i[fk.RxFrame.MISSED_RUN]
    link[Link.MISSED_TOTAL] = rx_i[fk.RxFrame.MISSED_TOTAL]
    flt[LinkFloat.APPLIED_U_F] = rx_f[fk.RxFloat.U_F]
    flt[LinkFloat.APPLIED_U_C] = rx_f[fk.RxFloat.U_C]
    rej = rx_i[fk.RxFrame.REJECTED_TOTAL]
    if rej != link[Link.TARGET_REJECTED_SEEN]:
        delta = rej - link[Link.TARGET_REJECTED_SEEN]
        link[Link.TARGET_REJECTED_SEEN] = rej
        link[Link.TARGET_REJECTED] += delta
        if link[Link.STRICT]:
            return set_fault(link, F_TARGET_REJECTED, link[Link.TICK], delta, 0)
    return True


@njit(nogil=True, cache=True)
def out_of_sequence(link, t):
    if t == link[Link.TICK]:
        link[Link.DUPLICATES] += 1
        if link[Link.STRICT]:
            return set_fault(link, F_DUPLICATE, link[Link.TICK], t, 0)
    else:
        link[Link.OUT_OF_ORDER] += 1
        if link[Link.STRICT]:
            return set_fault(link, F_OUT_OF_ORDER, link[Link.TICK], t, link[Link.TICK])
    return True


@njit(nogil=True, cache=True)
def await_sensor(link, rejects, flt, rx, lim_i, rx_i, rx_f, ts, expected, out, row0, behind, held_i, held_u):
    """UdpRig.await_sensor and _drain: y[expected] (or a newer one, not strict); False: a fault.
    ``behind``: ticks the host may have fallen behind (UdpRig.behind_max while armed, else 0). A frame
    a newer one supersedes then leaves what the host must still check and record of its tick k
    (k - expected = i): x_f and x_c in ``out``'s row ``row0 + k`` (if the record has it), its status
    and missed_run in ``held_i[:, i]``, and the DAC outputs over tick k (what y[k+1] reports) in
    ``held_u[:, i]``; the outputs over tick expected - 1 (what y[expected] reported) in flt
    BEHIND_U_F / BEHIND_U_C. Frames missing between queued ones are lost (strict: a fault)."""
    deadline = monotonic_ns(ts) + link[Link.TIMEOUT_NS]
    while True:
        n = recv_frame(link, rx, deadline, ts)
        if n < 0:
            return set_fault(link, F_TIMEOUT, link[Link.TICK], link[Link.TICK], 0)
        got = sensor_frame(link, rejects, rx, n, lim_i, flt, rx_i, rx_f)
        if got < 0:
            return False
        if got == 0:
            continue
        link[Link.T_RX] = monotonic_ns(ts)
        t = rx_i[fk.RxFrame.TICK]
        if t == expected:
            break
        if t < expected:
            if not out_of_sequence(link, t):
                return False
            continue
        link[Link.LOST] += t - expected
        if link[Link.STRICT]:
            return set_fault(link, F_LOST, t, expected, t)
        break
    if not accept_frame(link, flt, rx_i, rx_f):
        return False
    while True:  # frames queued behind it: the host is late, or the link duplicates / reorders
        n = c_recv(link[Link.FD], rx, rx.size, MSG_DONTWAIT)
        if n < 0:
            return True
        link[Link.RX_LEN] = n
        got = sensor_frame(link, rejects, rx, n, lim_i, flt, rx_i, rx_f)
        if got < 0:
            return False
        if got == 0:
            continue
        t, cur = rx_i[fk.RxFrame.TICK], link[Link.TICK]
        if t <= cur:
            if not out_of_sequence(link, t):
                return False
            continue
        link[Link.LATE] += t - cur
        link[Link.T_RX] = monotonic_ns(ts)
        i = cur - expected  # the superseded frame's place among the ticks never answered
        within = t - expected <= behind
        if within:
            if i == 0:  # y[expected] superseded: what it reported was output over the tick answered last
                flt[LinkFloat.BEHIND_U_F] = flt[LinkFloat.APPLIED_U_F]
                flt[LinkFloat.BEHIND_U_C] = flt[LinkFloat.APPLIED_U_C]
            row = row0 + cur
            if row < out.shape[1]:
                out[Signal.x_f_meas, row] = flt[LinkFloat.X_F]
                out[Signal.x_c, row] = flt[LinkFloat.X_C]
            held_i[0, i] = link[Link.STATUS]
            held_i[1, i] = link[Link.MISSED_RUN]
        if not accept_frame(link, flt, rx_i, rx_f):
            return False
        if link[Link.STRICT] and not within:
            return set_fault(link, F_HOST_LATE, t, t, cur)
        if t != cur + 1:  # a frame missing between queued ones
            link[Link.LOST] += t - cur - 1
            if link[Link.STRICT]:
                return set_fault(link, F_LOST, t, cur + 1, t)
        if within:
            held_u[0, i] = flt[LinkFloat.APPLIED_U_F]
            held_u[1, i] = flt[LinkFloat.APPLIED_U_C]


flush_stale(vars(), "riglink.inlined.sha256")  # the cached kernels match the sources they compile in
