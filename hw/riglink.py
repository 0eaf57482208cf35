"""The compiled rig loop's view of the UDP link (hw/rigloop.py): UdpRig's state and counters as
arrays the kernel reads and writes (:class:`Link`, :class:`LinkFloat`), what went wrong on it
(:class:`LinkFault`), and :class:`LinkArrays`, which ``UdpRig.compiled_link()`` fills and
``absorb_compiled`` reads back. No kernels: the layouts only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsa_mj.kernels.slots import Slots
from hw import frames_kernel as fk
from hw.protocol import Reject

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
