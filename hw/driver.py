"""``UdpRig``: the lab rig's real-time target over UDP, behind the Rig interface of dsa_mj/rig.py.

The target is the clock master (hw/PROTOCOL.md): it sends y[n] every tick and applies the command
that answers tick n. ``step(u_f, u_c)`` therefore sends u[n] for the last sensor frame received
and returns the next one, y[n+1]: the loop and the controllers run unchanged. SI units at this
interface (m, V, s); interferometer counts stay inside.

Faults are raised as :class:`hw.safety.RigFault` (reason, tick, message):

* no frame within ``timeout_s`` (or an ICMP refusal)           -> ``LINK_LOST``
* a malformed frame, or the target rejecting our commands       -> ``BAD_FRAME``  (strict)
* a duplicated, out-of-order or lost sensor frame               -> ``SEQUENCE``   (strict)
* newer frames queued before the host answered (host too slow)  -> ``DEADLINE``   (strict; the
  compiled rig loop tolerates ``behind_max`` ticks of it while armed: see UdpRig)

With ``strict=False`` the last four are counted in ``stats`` and the newest frame is used
(for timing studies); ``LINK_LOST`` is always raised. The socket binds to one specific local
address (the one routing to the target unless ``local_host`` is given), never a wildcard, and is
connected to the target so that the kernel drops datagrams from anyone else. It holds the rig's
key (``key``, hw/auth.py): its RESETs and COMMANDs are tagged with it, and it takes a session only
from an INFO frame tagged with it (the target holds the key too).
"""

from __future__ import annotations

import copy
import ipaddress
import math
import os
import select
import socket
from dataclasses import dataclass
from time import perf_counter, perf_counter_ns

from dsa_mj.params import ConfigError, RigParams
from dsa_mj.rig import Measurement
from hw import rigloop
from hw.auth import check_key, session_key
from hw.protocol import (
    HOST_LINK_TIMEOUT_S,
    CommandFlag,
    FrameDecoder,
    FrameEncoder,
    FrameError,
    FrameLimits,
    FrameType,
    InfoFrame,
    Mode,
    Reject,
    SensorFrame,
    Status,
    tag_ok,
)
from hw.safety import RigFault, TripReason

#: total time a reset may take, over all its attempts, s
DEFAULT_RESET_TIMEOUT_S = 1.0
DEFAULT_RESET_ATTEMPTS = 3

_LOCK_F, _LOCK_C, _ARMED = int(Status.LOCK_F), int(Status.LOCK_C), int(Status.ARMED)
_ARM, _DISARM, _REHOME = int(CommandFlag.ARM), int(CommandFlag.DISARM), int(CommandFlag.REHOME)
_SENSOR = FrameType.SENSOR
_INF = math.inf


@dataclass
class LinkStats:
    """Counters of the host's side of the link (since construction)."""

    sent: int = 0  #: datagrams sent
    received: int = 0  #: valid frames received
    bad_frames: int = 0  #: malformed datagrams (see ``UdpRig.rejects`` per reason)
    stale_session: int = 0  #: valid frames of an earlier session (discarded)
    duplicates: int = 0  #: a sensor frame for the tick already received
    out_of_order: int = 0  #: a sensor frame older than the last one received
    lost: int = 0  #: ticks whose sensor frame never arrived
    late: int = 0  #: ticks skipped because newer frames queued before the host answered
    target_rejected: int = 0  #: our frames the target reported as malformed
    unauthenticated: int = 0  #: INFO frames not tagged with this host's key (ignored)


def check_specific_address(addr: str, what: str) -> None:
    """Refuse a wildcard address: this driver binds and talks to one interface only."""
    try:
        ip = ipaddress.ip_address(addr.split("%")[0])
    except ValueError as e:
        raise ValueError(f"{what} {addr!r} is not a numeric IP address") from e
    if ip.is_unspecified:
        raise ValueError(f"refusing the wildcard {what} {addr!r}: give the specific address of the "
                         f"interface (127.0.0.1 for the emulator, the dedicated NIC for the lab rig)")


def resolve(host: str, port: int) -> tuple[int, tuple]:
    """(address family, socket address) of host:port for UDP; ValueError if impossible."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port {port!r} must be an integer in [0, 65535]")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise ValueError(f"cannot resolve host {host!r}: {e}") from e
    family, _, _, _, addr = infos[0]
    return family, addr


#: what a queued sensor datagram costs the receive buffer on Linux (its buffer, not its 100-odd bytes),
#: and frames of room beyond a stall of UdpRig.behind_max ticks
RCVBUF_BYTES_PER_FRAME = 2048
RCVBUF_SPARE_FRAMES = 64


class UdpRig:
    """The lab rig over UDP (implements :class:`dsa_mj.rig.Rig`). Units: m, V, s.

    ``host``, ``port``: the target. ``key``: the rig's key (hw/auth.py, the target's own).
    ``rig``: the RigParams the host assumes (fs, count resolution);
    a target reporting other values is refused with ConfigError. ``allow_arm``: without it
    :meth:`arm` raises and the rig can never move. ``timeout_s``: link-loss timeout. ``spin``:
    busy-wait for frames (lower latency, burns a core). See the module docstring for ``strict``.
    ``behind_max``: ticks the compiled rig loop (hw/rigloop.py) may fall behind while armed, for
    timing studies on a host that stalls: it answers the newest frame; the target held its outputs
    over the ticks never answered (misses: its watchdog bounds the stall as it happens, the host's
    supervisor after it); when the host catches up the controller steps through each of those ticks
    (told the outputs the target held), each is checked as every tick is (lock, the target's
    reports, stroke, the supervisor's checks on the outputs held, saturation), and its row keeps
    the x_f, x_c and DAC outputs the rig reported (hw/rigloop.py); a frame missing among them is
    lost (strict: a fault), so the socket's receive
    buffer is sized for behind_max frames (``rcvbuf_bytes``: what the kernel granted). 0 (the
    default): strict, a host a tick behind trips. The Python engine is always strict there.

    After each ``step``: ``status`` (:class:`hw.protocol.Status` bits of y[n]), ``missed_run`` /
    ``missed_total`` (the target's missed commands), ``applied`` (the DAC outputs over the last
    tick, V), ``t_rx_ns`` / ``t_tx_ns`` (perf_counter_ns when y[n] arrived and u[n] left).
    """

    def __init__(self, host: str, port: int, *, key: bytes, params: RigParams | None = None,
                 local_host: str | None = None,
                 timeout_s: float = HOST_LINK_TIMEOUT_S, reset_timeout_s: float = DEFAULT_RESET_TIMEOUT_S,
                 reset_attempts: int = DEFAULT_RESET_ATTEMPTS, allow_arm: bool = False,
                 strict: bool = True, spin: bool = False, behind_max: int = 0):
        for name, v in (("timeout_s", timeout_s), ("reset_timeout_s", reset_timeout_s)):
            if not 0 < v < _INF:
                raise ValueError(f"{name} = {v!r} s must be a positive number")
        if reset_attempts < 1:
            raise ValueError(f"reset_attempts = {reset_attempts} must be >= 1")
        if behind_max < 0:
            raise ValueError(f"behind_max = {behind_max} must be >= 0 ticks")
        if port == 0:
            raise ValueError("the target's port must be given (not 0)")
        self._key = check_key(key)
        self._session_key = b""
        self.params = params or RigParams.default()
        self.fs = self.params.fs_hz
        self._res = self.params.sensor.resolution_m
        self.timeout_s, self.reset_timeout_s, self.reset_attempts = timeout_s, reset_timeout_s, reset_attempts
        self.allow_arm, self.strict, self.spin, self.behind_max = allow_arm, strict, spin, behind_max

        family, target = resolve(host, port)
        check_specific_address(target[0], "target address")
        if local_host is None:  # the address the kernel would route from: specific, not a wildcard
            probe = socket.socket(family, socket.SOCK_DGRAM)
            try:
                probe.connect(target)
                local_host = probe.getsockname()[0]
            finally:
                probe.close()
        check_specific_address(local_host, "local address")
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind((local_host, 0) if family == socket.AF_INET else (local_host, 0, 0, 0))
            self._sock.connect(target)
        except OSError:
            self._sock.close()
            raise
        if behind_max:  # room for the frames of a stall the compiled loop may ride over (timing studies)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF,
                                  (behind_max + RCVBUF_SPARE_FRAMES) * RCVBUF_BYTES_PER_FRAME)
        #: the socket's receive buffer, bytes (the kernel caps a request at net.core.rmem_max, doubled)
        self.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self._sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self.address = target
        self.local_address = self._sock.getsockname()

        limits = FrameLimits.from_rig(self.params)  # counts off the rail, volts beyond the DAC: `value`
        self._enc = FrameEncoder(limits)
        self._dec = FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), limits=limits)
        self._rx = bytearray(2048)
        self._rxv = memoryview(self._rx)
        self.stats = LinkStats()
        self.target: InfoFrame | None = None  #: what the target said it is (after reset)
        self._meas = Measurement()
        self._session: int | None = None
        self._pending = 0
        self._target_rejected = 0
        self._closed = False
        self.tick = 0
        self.status = 0
        self.missed_run = 0
        self.missed_total = 0
        self.applied_u_f = 0.0
        self.applied_u_c = 0.0
        self.t_rx_ns = 0
        self.t_tx_ns = 0

    def __repr__(self) -> str:
        host, port = self.address[:2]
        return f"UdpRig({host}:{port}, tick={self.tick}, status={Status(self.status)!r})"

    def __enter__(self) -> UdpRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def rejects(self) -> dict[Reject, int]:
        """Malformed datagrams received, per reason."""
        return dict(self._dec.rejects)

    @property
    def applied(self) -> tuple[float, float]:
        """(u_f, u_c) the target's DACs output over the last tick, V (from the last sensor frame)."""
        return self.applied_u_f, self.applied_u_c

    @property
    def target_armed(self) -> bool:
        """The target reported ARMED in the last sensor frame."""
        return bool(self.status & _ARMED)

    # -- arming (the target applies commands only when armed) --------------------------------
    def arm(self) -> None:
        """Ask the target to apply commands from the next ``step`` on."""
        if not self.allow_arm:
            raise PermissionError("this UdpRig was opened with allow_arm=False: it never moves the rig "
                                  "(pass --arm to allow it)")
        self._pending = (self._pending | _ARM) & ~_DISARM

    def disarm(self) -> None:
        """Ask the target to zero its outputs with the next ``step``."""
        self._pending = (self._pending | _DISARM) & ~_ARM

    def disarm_now(self) -> None:
        """Zero the target's outputs and disarm it now (:meth:`zero_outputs`; best effort)."""
        self.zero_outputs()

    def zero_outputs(self) -> bool:
        """Send a DISARM now, outside the tick sequence (the target honours it whatever its tick).
        Best effort: False if it could not be sent."""
        self._pending &= ~_ARM
        if self._session is None or self._closed:
            return False
        try:
            self._sock.send(self._enc.command(self._session, self.tick, 0.0, 0.0, _DISARM,
                                              key=self._session_key))
        except OSError:
            return False
        self.stats.sent += 1
        return True

    # -- Rig interface ---------------------------------------------------------------------
    def reset(self, x_c0: float = 0.0) -> Measurement:
        """Start a new session: the target puts the carriage at x_c0 (m), tick 0, disarmed; y[0]."""
        self._check_open()
        per_attempt = self.reset_timeout_s / self.reset_attempts
        refused = False
        for _ in range(self.reset_attempts):
            # a fresh session id per attempt: a late answer to an earlier attempt is another
            # session's, ignored, and the target's last session is the one this host drives
            session = int.from_bytes(os.urandom(4), "little") or 1
            buf = self._enc.reset(session, x_c0, key=self._key)  # ValueError: x_c0 not finite, off the rail
            try:
                self._send(buf)
                if self._await_reset(session, perf_counter() + per_attempt):
                    return self._meas
            except RigFault as e:
                if e.reason is not TripReason.LINK_LOST:
                    raise
                refused = refused or "refused" in str(e)
        hint = (" (the datagrams were refused: nothing listens there)" if refused else
                " (nothing answers there, the target holds another rig key than this host's, or it serves "
                "another host's live session: it refuses a RESET from a second address until that host "
                "disarms or falls silent)")
        raise RigFault(TripReason.LINK_LOST, 0,
                       f"no answer to RESET from the target at {self.address[0]}:{self.address[1]} after "
                       f"{self.reset_attempts} attempts in {self.reset_timeout_s:g} s{hint}")

    def _await_reset(self, session: int, deadline: float) -> bool:
        info = None
        while True:
            try:
                n = self._recv(deadline)
            except RigFault as e:
                if "refused" in str(e):
                    raise
                return False
            try:
                f = self._dec.decode(self._rxv, n)
            except FrameError:
                self.stats.bad_frames += 1
                continue
            self.stats.received += 1
            if f.session != session:
                self.stats.stale_session += 1
                continue
            if f.TYPE is FrameType.INFO:
                if not tag_ok(self._key, self._rxv, n):  # not from a holder of the rig's key
                    self.stats.unauthenticated += 1
                    continue
                self._check_target(f)
                info = copy.copy(f)
            elif info is not None and f.tick == 0:
                self.target = info
                self._session = session
                self._session_key = session_key(self._key, session, info.nonce)
                self._pending = 0
                self._target_rejected = f.rejected_total
                self._accept(f)
                return True

    def _check_target(self, f: InfoFrame) -> None:
        if f.fs_hz != self.fs:
            raise ConfigError(f"the target at {self.address[0]}:{self.address[1]} samples at {f.fs_hz:g} Hz, "
                              f"this host expects fs = {self.fs:g} Hz (RigParams.fs_hz)")
        if f.resolution_m != self._res:
            raise ConfigError(f"the target counts {f.resolution_m:g} m per count, this host expects "
                              f"{self._res:g} m (RigParams.sensor.resolution_m)")

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Send u[n] = (u_f, u_c) V answering y[n]; return y[n+1] (the object is reused)."""
        if self._session is None:
            self._check_open()
            raise RuntimeError("UdpRig.step() before reset()")
        flags = self._pending
        buf = self._enc.command(self._session, self.tick, u_f, u_c, flags,  # ValueError if not finite
                                key=self._session_key)
        self._pending = 0
        self._send(buf)
        self.t_tx_ns = perf_counter_ns()
        self._await_sensor(self.tick + 1)
        return self._meas

    def rehome(self) -> None:
        """Re-establish interferometer lock: the REHOME flag goes out with the next command."""
        self._pending |= _REHOME

    def close(self) -> None:
        """Zero the target's outputs (best effort) and release the socket. Idempotent."""
        if self._closed:
            return
        self.zero_outputs()
        self._closed = True
        self._session = None
        self._sock.close()

    # -- internals -------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this UdpRig is closed")

    def _send(self, buf: bytearray) -> None:
        try:
            self._sock.send(buf)
        except ConnectionRefusedError as e:
            raise RigFault(TripReason.LINK_LOST, self.tick,
                           f"the target at {self.address[0]}:{self.address[1]} refused the datagram") from e
        self.stats.sent += 1

    def _recv(self, deadline: float) -> int:
        """Bytes of the next datagram in self._rx; RigFault(LINK_LOST) after ``deadline``."""
        sock, poll = self._sock, self._poll
        while True:
            remaining = deadline - perf_counter()
            if remaining <= 0:
                raise RigFault(TripReason.LINK_LOST, self.tick,
                               f"no frame from the target at {self.address[0]}:{self.address[1]} "
                               f"for {self.timeout_s:g} s after tick {self.tick}")
            if not poll.poll(0 if self.spin else max(1, math.ceil(remaining * 1e3))):
                continue
            try:
                n = sock.recv_into(self._rx)
            except BlockingIOError:
                continue
            except ConnectionRefusedError as e:
                raise RigFault(TripReason.LINK_LOST, self.tick,
                               f"the target at {self.address[0]}:{self.address[1]} refused our datagrams "
                               f"(nothing listening)") from e
            self.t_rx_ns = perf_counter_ns()
            return n

    def _take(self, n: int) -> SensorFrame | None:
        """A sensor frame of this session from self._rx, or None (counted); raises when strict."""
        try:
            f = self._dec.decode(self._rxv, n)
        except FrameError as e:
            self.stats.bad_frames += 1
            if self.strict:
                raise RigFault(TripReason.BAD_FRAME, self.tick,
                               f"malformed frame from the target: {e}") from e
            return None
        self.stats.received += 1
        if f.session != self._session:
            self.stats.stale_session += 1
            return None
        return f if f.TYPE is _SENSOR else None

    def _await_sensor(self, expected: int) -> None:
        deadline = perf_counter() + self.timeout_s
        while True:
            f = self._take(self._recv(deadline))
            if f is None:
                continue
            t = f.tick
            if t == expected:
                break
            if t < expected:
                self._out_of_sequence(t)
                continue
            self.stats.lost += t - expected
            if self.strict:
                raise RigFault(TripReason.SEQUENCE, t,
                               f"sensor frame(s) for tick {expected}..{t - 1} lost (received tick {t})")
            break
        self._accept(f)
        self._drain()

    def _drain(self) -> None:
        """Frames already queued behind the one just accepted: the host is late, or the link
        duplicates / reorders."""
        sock, poll = self._sock, self._poll
        while poll.poll(0):
            try:
                n = sock.recv_into(self._rx)
            except BlockingIOError:
                return
            except ConnectionRefusedError as e:
                raise RigFault(TripReason.LINK_LOST, self.tick, "the target refused our datagrams") from e
            f = self._take(n)
            if f is None:
                continue
            t, cur = f.tick, self.tick
            if t <= cur:
                self._out_of_sequence(t)
                continue
            self.stats.late += t - cur
            self.t_rx_ns = perf_counter_ns()
            self._accept(f)
            if self.strict:
                raise RigFault(TripReason.DEADLINE, t, f"the host fell behind: y[{t}] arrived before it "
                                                       f"answered y[{cur}]")

    def _out_of_sequence(self, t: int) -> None:
        if t == self.tick:
            self.stats.duplicates += 1
            what = f"duplicated sensor frame for tick {t}"
        else:
            self.stats.out_of_order += 1
            what = f"out-of-order sensor frame for tick {t} after tick {self.tick}"
        if self.strict:
            raise RigFault(TripReason.SEQUENCE, self.tick, what)

    def _accept(self, f: SensorFrame) -> None:
        """y[n] from a sensor frame: counts -> metres, status, the target's counters."""
        m, res = self._meas, self._res
        self.tick = m.tick = f.tick
        st = f.status
        m.x_f = f.counts_f * res
        m.x_c = f.counts_c * res
        m.lock_f = bool(st & _LOCK_F)
        m.lock_c = bool(st & _LOCK_C)
        self.status = st
        self.missed_run = f.missed_run
        self.missed_total = f.missed_total
        self.applied_u_f = f.u_f
        self.applied_u_c = f.u_c
        rej = f.rejected_total
        if rej != self._target_rejected:
            delta = rej - self._target_rejected
            self._target_rejected = rej
            self.stats.target_rejected += delta
            if self.strict:
                raise RigFault(TripReason.BAD_FRAME, f.tick,
                               f"the target rejected {delta} of our frames as malformed")

    # -- the compiled rig loop (hw/rigloop.py) --------------------------------------------------
    def compiled_link(self) -> rigloop.LinkArrays:
        """This link's state as the compiled rig loop's arrays (after reset: a session)."""
        if self._session is None:
            self._check_open()
            raise RuntimeError("UdpRig.compiled_link() before reset()")
        la = rigloop.LinkArrays.new(fd=self._sock.fileno(), session=self._session,
                                    session_key=self._session_key, limits=self._dec.limits)
        L, F, m = rigloop.Link, rigloop.LinkFloat, self._meas
        link, flt = la.link, la.flt
        link[L.TICK], link[L.PENDING], link[L.STATUS] = self.tick, self._pending, self.status
        link[L.MISSED_RUN], link[L.MISSED_TOTAL] = self.missed_run, self.missed_total
        link[L.TARGET_REJECTED_SEEN] = self._target_rejected
        link[L.STRICT], link[L.TIMEOUT_NS] = int(self.strict), round(self.timeout_s * 1e9)
        link[L.T_RX], link[L.T_TX] = self.t_rx_ns, self.t_tx_ns
        link[L.BEHIND_MAX] = self.behind_max
        flt[F.X_F], flt[F.X_C] = m.x_f, m.x_c
        flt[F.APPLIED_U_F], flt[F.APPLIED_U_C] = self.applied_u_f, self.applied_u_c
        flt[F.RESOLUTION] = self._res
        return la

    def absorb_compiled(self, la: rigloop.LinkArrays) -> None:
        """Take back the state the compiled rig loop left in ``la``: tick, y[n], the target's
        counters, the stats and rejects (added), as if every tick had gone through :meth:`step`."""
        L, F, link, flt = rigloop.Link, rigloop.LinkFloat, la.link, la.flt
        m = self._meas
        self.tick = m.tick = int(link[L.TICK])
        st = self.status = int(link[L.STATUS])
        m.x_f, m.x_c = float(flt[F.X_F]), float(flt[F.X_C])
        m.lock_f, m.lock_c = bool(st & _LOCK_F), bool(st & _LOCK_C)
        self.missed_run, self.missed_total = int(link[L.MISSED_RUN]), int(link[L.MISSED_TOTAL])
        self.applied_u_f, self.applied_u_c = float(flt[F.APPLIED_U_F]), float(flt[F.APPLIED_U_C])
        self._pending, self._target_rejected = int(link[L.PENDING]), int(link[L.TARGET_REJECTED_SEEN])
        self.t_rx_ns, self.t_tx_ns = int(link[L.T_RX]), int(link[L.T_TX])
        s = self.stats
        s.sent += int(link[L.SENT])
        s.received += int(link[L.RECEIVED])
        s.bad_frames += int(link[L.BAD_FRAMES])
        s.stale_session += int(link[L.STALE_SESSION])
        s.duplicates += int(link[L.DUPLICATES])
        s.out_of_order += int(link[L.OUT_OF_ORDER])
        s.lost += int(link[L.LOST])
        s.late += int(link[L.LATE])
        s.target_rejected += int(link[L.TARGET_REJECTED])
        self._dec.accepted += int(link[L.ACCEPTED])
        for reason, n in zip(Reject, la.rejects.tolist(), strict=True):
            self._dec.rejects[reason] += n

    def compiled_fault(self, la: rigloop.LinkArrays) -> RigFault:
        """The RigFault this driver raises for the link fault the compiled rig loop recorded in ``la``
        (the same reasons and words as :meth:`step`)."""
        L, F = rigloop.Link, rigloop.LinkFault
        code, tick = la.fault(), int(la.link[L.FAULT_TICK])
        a, b = int(la.link[L.FAULT_A]), int(la.link[L.FAULT_B])
        host, port = self.address[0], self.address[1]
        if code is F.TIMEOUT:
            return RigFault(TripReason.LINK_LOST, tick, f"no frame from the target at {host}:{port} for "
                                                        f"{self.timeout_s:g} s after tick {a}")
        if code is F.SEND_REFUSED:
            return RigFault(TripReason.LINK_LOST, tick, f"the target at {host}:{port} refused the datagram")
        if code is F.MALFORMED:
            try:
                FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), limits=self._dec.limits).decode(
                    la.datagram())
                why = "malformed"
            except FrameError as e:
                why = str(e)
            return RigFault(TripReason.BAD_FRAME, tick, f"malformed frame from the target: {why}")
        if code is F.LOST:
            return RigFault(TripReason.SEQUENCE, tick,
                            f"sensor frame(s) for tick {a}..{b - 1} lost (received tick {b})")
        if code is F.DUPLICATE:
            return RigFault(TripReason.SEQUENCE, tick, f"duplicated sensor frame for tick {a}")
        if code is F.OUT_OF_ORDER:
            return RigFault(TripReason.SEQUENCE, tick,
                            f"out-of-order sensor frame for tick {a} after tick {b}")
        if code is F.HOST_LATE:
            return RigFault(TripReason.DEADLINE, tick, f"the host fell behind: y[{a}] arrived before it "
                                                       f"answered y[{b}]")
        if code is F.TARGET_REJECTED:
            return RigFault(TripReason.BAD_FRAME, tick, f"the target rejected {a} of our frames as malformed")
        if code is F.SKIPPED:
            return RigFault(TripReason.SEQUENCE, tick, f"the rig went from tick {a} to tick {b}")
        raise ValueError(f"no link fault recorded (link[FAULT] = {code.name})")

    @property
    def mode(self) -> Mode | None:
        """The target's clock mode (after reset)."""
        return None if self.target is None else Mode(self.target.mode)
