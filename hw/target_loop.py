"""The emulator's compiled wallclock mode: the emulated target keeps its 20 kHz clock itself, in one
numba kernel (:func:`serve_session`) that runs a session in a worker thread without the interpreter.

Per tick n (the timing contract, dsa_mj/rig.py; hw/PROTOCOL.md):

1. at t_n = t_0 + n Ts (CLOCK_MONOTONIC, busy-polling the socket until then) y[n] is sampled from the
   plant kernel's state, encoded (SENSOR, CRC32) and sent;
2. until t_n + d (the deadline, default ``RigParams.delay_s``) the socket is busy-polled
   (``MSG_DONTWAIT``) for the COMMAND answering tick n; each datagram gets the decoder's checks
   (hw/frames_kernel.py: length, magic, version, type, CRC, ranges), then the session, the peer's
   address and the HMAC tag under the session's key: a malformed or stranger's frame is counted
   (rejected / foreign / unauthenticated) and never holds off the host timeout;
3. the command (flags ARM / DISARM / REHOME, the values clipped to the DAC range) or, past the
   deadline, a miss (the previous output held; ``miss_limit`` misses in a row zero it: WATCHDOG) is
   applied and the plant kernel advances one tick (:func:`dsa_mj.sim.linear_rig.linear_step`, which
   models the command delay d itself);
4. the target's own latency (y[n] sent -> its command received, on time or late) goes into an
   array; a tick whose previous work ended after t_n is an overrun; a tick more than Ts late re-anchors
   the clock (``reanchored``).

Before the host's first command the kernel waits in ``poll(2)`` (no busy loop): the clock starts
with that command, as in the Python engine (hw/emulator.py). The kernel returns to Python only for
an authentic RESET (the Python side applies the session rules, answers INFO and starts the kernel
again), the host gone (no valid frame of the session for ``session_timeout_s``), a stop request
(the ``STOP`` slot, set by :meth:`TargetLoop.run` from another thread) or an error.

Faults (hw/faults.py) the kernel applies: drop, late, duplicate, lock_loss, stuck_sensor, silent,
amp_fault; corrupt and reorder need per-frame copies and a random stream: they stay with the Python
engine (``engine="python"``; lock-step keeps every fault). The plant: :class:`LinearRig` only; the
MuJoCo plant is served by the Python engine.

The kernels call ctypes functions (libc, zlib, libcrypto), so numba cannot cache them: they compile
when a :class:`TargetLoop` is built (seconds), before anything is served.
"""

from __future__ import annotations

import socket
import struct
import threading
from time import monotonic_ns as py_monotonic_ns
from time import perf_counter

import numpy as np
from numba import njit

from dsa_mj.kernels.slots import Slots
from dsa_mj.sim.linear_rig import LinearRig, LinearState, linear_at_end_stop, linear_rehome, linear_step
from hw import frames_kernel as fk
from hw.faults import Fault, FaultKind
from hw.protocol import CommandFlag, FrameLimits, FrameType, Status
from hw.realtime import MSG_DONTWAIT, POLLIN, SOCKADDR_BYTES, c_poll, c_recvfrom, c_sendto, monotonic_ns

#: the fault kinds the compiled loop applies, by their code in the kernel's fault table
COMPILED_FAULTS = (FaultKind.DROP, FaultKind.LATE, FaultKind.DUPLICATE, FaultKind.LOCK_LOSS,
                   FaultKind.STUCK_SENSOR, FaultKind.SILENT, FaultKind.AMP_FAULT)
K_DROP, K_LATE, K_DUPLICATE, K_LOCK_LOSS, K_STUCK, K_SILENT, K_AMP = range(len(COMPILED_FAULTS))
RING = 64  #: sensor frames whose send time is kept, to time late answers too
IDLE_POLL_MS = 10  #: poll(2) timeout before the clock runs (the stop flag is checked between)

EV_STOP, EV_RESET, EV_HOST_GONE = 1, 2, 3  #: why serve_session returned
_R_NONE, _R_CMD, _R_LATE, _R_BAD, _R_RESET = 0, 1, 2, 3, 4
_PH_WAIT_TICK, _PH_WAIT_CMD = 0, 1

_ARM, _DISARM, _REHOME = int(CommandFlag.ARM), int(CommandFlag.DISARM), int(CommandFlag.REHOME)
_LOCK_F, _LOCK_C, _STROKE_SWITCH, _AMP_FAULT = (int(Status.LOCK_F), int(Status.LOCK_C),
                                                 int(Status.STROKE_SWITCH), int(Status.AMP_FAULT))
_ARMED, _ZEROED, _CMD_MISSED, _WATCHDOG = (int(Status.ARMED), int(Status.OUTPUTS_ZEROED),
                                           int(Status.CMD_MISSED), int(Status.WATCHDOG))
_ACCEPT = fk.type_mask((FrameType.COMMAND, FrameType.RESET))


class TargetCfg(Slots):
    """The compiled target's configuration (int64 array ``cfg``)."""

    FD = "the socket's file descriptor"
    TS_NS = "Ts, ns"
    DEADLINE_NS = "the command deadline after y[n] left, ns"
    MISS_LIMIT = "consecutive misses that zero the outputs"
    SESSION_TIMEOUT_NS = "no valid frame of the session for this long: the host is gone, ns"
    PEER_LEN = "bytes of the peer's sockaddr compared (8: IPv4 family, port, address; 28: IPv6)"
    PEER_SOCKLEN = "the peer's sockaddr length for sendto (16: IPv4; 28: IPv6)"


class TargetState(Slots):
    """The compiled target's state (int64 array ``st``), read by the Python side between runs."""

    SESSION = "the live session id"
    TICK = "n: y[n] is the next or the last sensor frame sent"
    T0 = "t_0 of the clock, ns (CLOCK_MONOTONIC)"
    RUNNING = "the clock runs (after the session's first command)"
    PHASE = "0: waiting to send y[n]; 1: y[n] sent, waiting for u[n]"
    AWAITING = "y[n] sent, its command not yet in"
    ARMED = "the target applies commands"
    WATCHDOG = "outputs zeroed after miss_limit misses (until ARM)"
    MISSED_RUN = "consecutive missed commands"
    MISSED_TOTAL = "missed commands in the session"
    REJECTED_TOTAL = "malformed datagrams from the peer in the session"
    CMD_MISSED = "the last tick's command missed"
    LOCK_LOST_F = "x_f lock lost at the target (a fault or a count off range; until REHOME)"
    LOCK_LOST_C = "x_c lock lost at the target (a count off range; until REHOME)"
    RELEASED = "the peer's last frame was a DISARM: another host may take over"
    STUCK_ON = "the x_f count is frozen (STUCK_SENSOR)"
    STUCK_COUNT = "the frozen x_f count"
    SILENT = "the link is silent both ways (SILENT, until the next RESET)"
    AMP_FAULT = "the amplifier is faulted"
    LATE = "y[n] leaves at the deadline (LATE)"
    DROPPED = "y[n] was not sent (DROP)"
    COUNTS_F = "the last x_f count"
    COUNTS_C = "the last x_c count"
    STATUS = "status bits of the last sensor frame built"
    LAST_HEARD = "when the session's host was last heard (a valid, tagged frame), ns"
    SENT_TICK = "the last tick whose sensor frame was sent"
    LAT_TICK = "the last tick whose answer was timed"
    N_LAT = "latencies recorded (the array's first entries)"
    SEND_NOW = "on entry: build and send y[TICK] first (a new session's y[0])"
    STOP = "set from another thread: return EV_STOP"
    RX_N = "bytes of the RESET left in the receive buffer (EV_RESET)"
    SRC_LEN = "its source's sockaddr length"
    CMD_FLAGS = "flags of the command being applied"


class TargetOut(Slots):
    """The compiled target's float state (float64 array ``out``)."""

    U_F = "u_f applied now (the DAC), V"
    U_C = "u_c applied now, V"
    CMD_U_F = "u_f of the command being applied, V"
    CMD_U_C = "u_c of the command being applied, V"
    DAC_MAX = "the DAC range, V (configuration)"
    RES = "the interferometer resolution, m (configuration)"


class TargetStats(Slots):
    """The compiled target's counters (int64 array ``stats``), over all its sessions."""

    TICKS = "plant steps"
    COMMANDS = "commands applied on time"
    MISSED = "ticks whose command missed"
    STALE = "commands for another tick, or late ones (discarded)"
    FOREIGN = "valid frames from another peer or session (ignored)"
    UNAUTHENTICATED = "RESETs and the session's COMMANDs not tagged with the key (refused)"
    OUT_OF_RANGE = "positions no count could report: lock lost"
    OVERRUNS = "ticks that started late: the previous tick's work ended after t_n"
    REANCHORED = "ticks more than Ts late: the clock re-anchored"
    REJ_LENGTH = "malformed datagrams: length"
    REJ_MAGIC = "malformed datagrams: magic"
    REJ_VERSION = "malformed datagrams: version"
    REJ_TYPE = "malformed datagrams: type"
    REJ_CRC = "malformed datagrams: crc"
    REJ_FLAGS = "malformed datagrams: flags"
    REJ_VALUE = "malformed datagrams: value"


assert [m.name for m in TargetStats][-len(fk.REJECTS):] == [f"REJ_{r.name}" for r in fk.REJECTS]
_REJ0 = int(TargetStats.REJ_LENGTH)


# -- addresses ----------------------------------------------------------------------------------
def sockaddr(addr: tuple, family: int) -> tuple[np.ndarray, int]:
    """(sockaddr bytes in a uint8[SOCKADDR_BYTES], bytes compared) of a Python socket address."""
    buf = np.zeros(SOCKADDR_BYTES, dtype=np.uint8)
    if family == socket.AF_INET:
        raw = struct.pack("=H", family) + struct.pack(">H", addr[1]) + socket.inet_pton(family, addr[0])
    else:
        flow, scope = (addr[2], addr[3]) if len(addr) >= 4 else (0, 0)
        raw = (struct.pack("=H", family) + struct.pack(">HI", addr[1], flow)
               + socket.inet_pton(family, addr[0]) + struct.pack("=I", scope))
    buf[:len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    return buf, len(raw)


def address(buf: np.ndarray) -> tuple:
    """The Python socket address of a sockaddr (IPv4 or IPv6) in ``buf``."""
    raw = bytes(buf[:28])
    (family,) = struct.unpack_from("=H", raw)
    if family == socket.AF_INET:
        return socket.inet_ntop(family, raw[4:8]), struct.unpack_from(">H", raw, 2)[0]
    port, flow = struct.unpack_from(">HI", raw, 2)
    return socket.inet_ntop(family, raw[8:24]), port, flow, struct.unpack_from("=I", raw, 24)[0]


# -- the kernel's parts --------------------------------------------------------------------------
@njit(nogil=True)
def _disarm(st, out):
    st[TargetState.ARMED] = 0
    out[TargetOut.U_F] = out[TargetOut.U_C] = 0.0


@njit(nogil=True)
def _active(faults, i, n):
    kind, t0, nt = faults[i, 0], faults[i, 1], faults[i, 2]
    if kind == K_LOCK_LOSS or kind == K_SILENT or nt == 0:
        return n >= t0
    return t0 <= n < t0 + nt


@njit(nogil=True)
def _faults_at(st, out, faults, n):
    """The fault state at tick n (hw.faults.FaultInjector.at, as Emulator._apply_faults applies it)."""
    st[TargetState.LATE] = st[TargetState.DROPPED] = 0
    if faults.shape[0] == 0:
        return
    late = amp = stuck = False
    for i in range(faults.shape[0]):
        if not _active(faults, i, n):
            continue
        kind = faults[i, 0]
        if kind == K_LOCK_LOSS and n == faults[i, 1]:
            st[TargetState.LOCK_LOST_F] = 1
        elif kind == K_SILENT and n == faults[i, 1]:
            st[TargetState.SILENT] = 1
        elif kind == K_AMP:
            amp = True
        elif kind == K_STUCK:
            stuck = True
        elif kind == K_LATE:
            late = True
    st[TargetState.LATE] = late
    if amp and not st[TargetState.AMP_FAULT]:
        _disarm(st, out)
    st[TargetState.AMP_FAULT] = amp
    if stuck and not st[TargetState.STUCK_ON]:
        st[TargetState.STUCK_ON] = 1
        st[TargetState.STUCK_COUNT] = st[TargetState.COUNTS_F]
    elif not stuck:
        st[TargetState.STUCK_ON] = 0


@njit(nogil=True)
def _counts(y, res, lim, stats):
    """(ok, counts) of a position y (m): not ok when no count can report it (Emulator._counts)."""
    c = np.rint(y / res)
    if not (lim[2] <= c <= lim[3]):  # NaN fails too
        stats[TargetStats.OUT_OF_RANGE] += 1
        return False, 0
    return True, np.int64(c)


@njit(nogil=True)
def _build(st, out, stats, lim, tx, p, x):
    """Encode y[tick] from the plant kernel's state and the target's (Emulator._build)."""
    res = out[TargetOut.RES]
    lock_f = x[LinearState.LOCK_F] != 0.0 and not st[TargetState.LOCK_LOST_F]
    if lock_f:
        ok, c = _counts(x[LinearState.Y_F], res, lim, stats)
        if ok:
            st[TargetState.COUNTS_F] = c
        else:
            lock_f = False
            st[TargetState.LOCK_LOST_F] = 1
    lock_c = x[LinearState.LOCK_C] != 0.0 and not st[TargetState.LOCK_LOST_C]
    if lock_c:
        ok, c = _counts(x[LinearState.Y_C], res, lim, stats)
        if ok:
            st[TargetState.COUNTS_C] = c
        else:
            lock_c = False
            st[TargetState.LOCK_LOST_C] = 1
    s = (_LOCK_F if lock_f else 0) | (_LOCK_C if lock_c else 0)
    s |= _ARMED if st[TargetState.ARMED] else _ZEROED
    if linear_at_end_stop(p, x):
        s |= _STROKE_SWITCH
    if st[TargetState.AMP_FAULT]:
        s |= _AMP_FAULT
    if st[TargetState.CMD_MISSED]:
        s |= _CMD_MISSED
    if st[TargetState.WATCHDOG]:
        s |= _WATCHDOG
    st[TargetState.STATUS] = s
    cf = st[TargetState.STUCK_COUNT] if st[TargetState.STUCK_ON] else st[TargetState.COUNTS_F]
    fk.encode_sensor(tx, st[TargetState.SESSION], st[TargetState.TICK], cf, st[TargetState.COUNTS_C],
                     out[TargetOut.U_F], out[TargetOut.U_C], s, st[TargetState.MISSED_RUN],
                     st[TargetState.MISSED_TOTAL], st[TargetState.REJECTED_TOTAL])


@njit(nogil=True)
def _transmit(cfg, st, faults, t_sent, tx, peer, now):
    """Send y[tick] as the faults allow; from now on its command is awaited (Emulator._transmit)."""
    st[TargetState.AWAITING] = 1
    if st[TargetState.SILENT]:
        return
    n = st[TargetState.TICK]
    st[TargetState.SENT_TICK] = n
    t_sent[n % RING] = now
    copies = 1
    for i in range(faults.shape[0]):
        if _active(faults, i, n):
            if faults[i, 0] == K_DROP:
                copies = 0
                break
            if faults[i, 0] == K_DUPLICATE:
                copies = 2
    if copies == 0:
        st[TargetState.DROPPED] = 1
    plen = np.uint32(cfg[TargetCfg.PEER_SOCKLEN])
    for _ in range(copies):  # a failed send: the host went away, its silence is handled by the timeout
        c_sendto(cfg[TargetCfg.FD], tx.ctypes, fk.SENSOR_SIZE, 0, peer.ctypes, plen)


@njit(nogil=True)
def _advance(cfg, st, out, stats, faults, lim, tx, cmd, m, p, x, rng):
    """Apply u[n] (``cmd``) or a miss, step the plant to n+1, build y[n+1] (Emulator._advance)."""
    st[TargetState.AWAITING] = 0
    if cmd:
        fl = st[TargetState.CMD_FLAGS]
        if fl & _DISARM:
            _disarm(st, out)
        elif fl & _ARM and not st[TargetState.AMP_FAULT]:
            st[TargetState.ARMED] = 1
            st[TargetState.WATCHDOG] = 0
        if fl & _REHOME:
            linear_rehome(p, x, rng)
            st[TargetState.LOCK_LOST_F] = st[TargetState.LOCK_LOST_C] = 0
        if st[TargetState.ARMED]:
            r = out[TargetOut.DAC_MAX]
            out[TargetOut.U_F] = min(max(out[TargetOut.CMD_U_F], -r), r)
            out[TargetOut.U_C] = min(max(out[TargetOut.CMD_U_C], -r), r)
        st[TargetState.MISSED_RUN] = 0
        st[TargetState.CMD_MISSED] = 0
        stats[TargetStats.COMMANDS] += 1
    else:
        st[TargetState.MISSED_RUN] += 1
        st[TargetState.MISSED_TOTAL] += 1
        st[TargetState.CMD_MISSED] = 1
        stats[TargetStats.MISSED] += 1
        if st[TargetState.ARMED] and st[TargetState.MISSED_RUN] >= cfg[TargetCfg.MISS_LIMIT]:
            _disarm(st, out)
            st[TargetState.WATCHDOG] = 1
    n = st[TargetState.TICK] + 1
    _faults_at(st, out, faults, n)
    if st[TargetState.AMP_FAULT] or not st[TargetState.ARMED]:
        out[TargetOut.U_F] = out[TargetOut.U_C] = 0.0
    linear_step(m, p, x, rng, out[TargetOut.U_F], out[TargetOut.U_C])
    st[TargetState.TICK] = n
    stats[TargetStats.TICKS] += 1
    _build(st, out, stats, lim, tx, p, x)


@njit(nogil=True)
def _same_peer(src, srclen, peer, n):
    if srclen < n:
        return False
    for i in range(n):
        if src[i] != peer[i]:
            return False
    return True


@njit(nogil=True)
def _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts):
    """Read and judge one datagram (Emulator._receive): _R_CMD (the command for this tick is in
    CMD_*), _R_LATE, _R_BAD (malformed, from the peer), _R_RESET (an authentic RESET in rx), _R_NONE."""
    srclen[0] = SOCKADDR_BYTES
    n = c_recvfrom(cfg[TargetCfg.FD], rx.ctypes, rx.size, MSG_DONTWAIT, src.ctypes, srclen.ctypes)
    if n < 0:
        return _R_NONE
    t = fk.check_frame(rx, n, _ACCEPT, lim)
    from_peer = _same_peer(src, srclen[0], peer, cfg[TargetCfg.PEER_LEN])
    if t < 0:
        stats[_REJ0 - 1 - t] += 1
        if from_peer and not st[TargetState.SILENT]:
            st[TargetState.REJECTED_TOTAL] += 1
            return _R_BAD
        return _R_NONE
    if t == fk.T_RESET:
        if not fk.tag_ok(keys[0], ctx, dig, rx, n):  # not from a holder of the rig's key
            stats[TargetStats.UNAUTHENTICATED] += 1
            return _R_NONE
        st[TargetState.RX_N] = n
        st[TargetState.SRC_LEN] = srclen[0]
        return _R_RESET
    if st[TargetState.SILENT]:
        return _R_NONE
    if not from_peer or fk.rd_u32(rx, fk.OFF_SESSION) != st[TargetState.SESSION]:
        stats[TargetStats.FOREIGN] += 1
        return _R_NONE
    if not fk.tag_ok(keys[1], ctx, dig, rx, n):  # not the session's host
        stats[TargetStats.UNAUTHENTICATED] += 1
        return _R_NONE
    now = monotonic_ns(ts)
    st[TargetState.LAST_HEARD] = now
    tick = fk.rd_i64(rx, fk.C_TICK)
    if st[TargetState.RUNNING] and st[TargetState.LAT_TICK] < tick <= st[TargetState.SENT_TICK] < tick + RING:
        st[TargetState.LAT_TICK] = tick  # the round trip of the frame it answers, once per tick
        k = st[TargetState.N_LAT]
        if k < lat.size:
            lat[k] = now - t_sent[tick % RING]
            st[TargetState.N_LAT] = k + 1
    flags = fk.rd_u32(rx, fk.C_FLAGS)
    st[TargetState.RELEASED] = 1 if flags & _DISARM else 0
    if flags & _DISARM:  # honoured whatever tick it carries
        _disarm(st, out)
    if tick != st[TargetState.TICK] or not st[TargetState.AWAITING]:
        stats[TargetStats.STALE] += 1
        return _R_NONE
    st[TargetState.AWAITING] = 0
    if st[TargetState.LATE]:
        stats[TargetStats.STALE] += 1
        return _R_LATE
    st[TargetState.CMD_FLAGS] = flags
    out[TargetOut.CMD_U_F] = fk.rd_f64(rx, fk.C_U_F)
    out[TargetOut.CMD_U_C] = fk.rd_f64(rx, fk.C_U_C)
    return _R_CMD


@njit(nogil=True)
def serve_session(cfg, st, out, stats, lat, t_sent, faults, lim, rx, tx, src, srclen, peer, pfd, keys,
                  ctx, dig, ts, m, p, x, rng):
    """Serve the live session until an event (EV_STOP, EV_RESET, EV_HOST_GONE; module docstring).
    ``keys``: uint8[2, 256], the rig's HMAC key then the session's (fk.hmac_key); m, p, x, rng: the
    LinearRig's kernel arrays."""
    ts_ns, dl = cfg[TargetCfg.TS_NS], cfg[TargetCfg.DEADLINE_NS]
    if st[TargetState.SEND_NOW]:
        st[TargetState.SEND_NOW] = 0
        _faults_at(st, out, faults, st[TargetState.TICK])
        _build(st, out, stats, lim, tx, p, x)
        _transmit(cfg, st, faults, t_sent, tx, peer, monotonic_ns(ts))
    while True:
        if st[TargetState.STOP]:
            return EV_STOP
        now = monotonic_ns(ts)
        if now - st[TargetState.LAST_HEARD] > cfg[TargetCfg.SESSION_TIMEOUT_NS]:
            return EV_HOST_GONE
        if not st[TargetState.RUNNING]:  # before the session's first command: block in poll(2)
            if c_poll(pfd.ctypes, 1, IDLE_POLL_MS) <= 0:
                continue
            r = _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts)
            if r == _R_RESET:
                return EV_RESET
            if r == _R_CMD:  # the clock starts with the first command
                st[TargetState.T0] = monotonic_ns(ts) - st[TargetState.TICK] * ts_ns
                st[TargetState.RUNNING] = 1
                _advance(cfg, st, out, stats, faults, lim, tx, True, m, p, x, rng)
                st[TargetState.PHASE] = _PH_WAIT_TICK
            continue
        t_n = st[TargetState.T0] + st[TargetState.TICK] * ts_ns
        if st[TargetState.PHASE] == _PH_WAIT_TICK:
            t_send = t_n + (dl if st[TargetState.LATE] else 0)
            if now < t_send:
                r = _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts)
                if r == _R_RESET:
                    return EV_RESET
                continue
            if now - t_send > ts_ns:  # a whole tick late (the OS took the CPU): re-anchor the clock
                stats[TargetStats.REANCHORED] += 1
                st[TargetState.T0] += now - t_send
            _transmit(cfg, st, faults, t_sent, tx, peer, now)
            st[TargetState.PHASE] = _PH_WAIT_CMD
            continue
        cmd = False
        if now < t_n + dl:
            r = _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts)
            if r == _R_RESET:
                return EV_RESET
            if r != _R_CMD:
                continue
            cmd = True
        _advance(cfg, st, out, stats, faults, lim, tx, cmd, m, p, x, rng)
        st[TargetState.PHASE] = _PH_WAIT_TICK
        if monotonic_ns(ts) > st[TargetState.T0] + st[TargetState.TICK] * ts_ns:
            stats[TargetStats.OVERRUNS] += 1  # this tick's work ended after the next one's start


# -- the Python side ---------------------------------------------------------------------------
def unsupported(rig, faults) -> str:
    """Why the compiled loop cannot serve ``rig`` with ``faults`` ("" when it can): one line."""
    if type(rig) is not LinearRig:
        return (f"the compiled wallclock engine serves the linear plant (LinearRig) only, not "
                f"{type(rig).__name__}")
    bad = sorted({f.kind.value for f in faults if f.kind not in COMPILED_FAULTS})
    if bad:
        return f"the compiled wallclock engine does not inject {', '.join(bad)} faults"
    return ""


class TargetLoop:
    """The arrays of :func:`serve_session` for one emulator, and the thread that runs it.

    ``sock``: the emulator's bound non-blocking UDP socket; ``rig``: a :class:`LinearRig` (its
    kernel arrays are stepped in place); ``key``: the rig's key. Building compiles the kernel.
    """

    def __init__(self, sock: socket.socket, rig: LinearRig, *, key: bytes, ts_ns: int, deadline_ns: int,
                 miss_limit: int, session_timeout_s: float, limits: FrameLimits, dac_max_V: float,
                 resolution_m: float, faults: tuple[Fault, ...] = (), latency_capacity: int = 1 << 20):
        why = unsupported(rig, faults)
        if why:
            raise ValueError(f"{why}: the python engine serves it")
        self.rig = rig
        self._family = sock.family
        self.cfg = np.zeros(len(TargetCfg), dtype=np.int64)
        self.cfg[TargetCfg.FD] = sock.fileno()
        self.cfg[TargetCfg.TS_NS], self.cfg[TargetCfg.DEADLINE_NS] = ts_ns, deadline_ns
        self.cfg[TargetCfg.MISS_LIMIT] = miss_limit
        self.cfg[TargetCfg.SESSION_TIMEOUT_NS] = round(session_timeout_s * 1e9)
        self.st = np.zeros(len(TargetState), dtype=np.int64)
        self.out = np.zeros(len(TargetOut), dtype=np.float64)
        self.out[TargetOut.DAC_MAX], self.out[TargetOut.RES] = dac_max_V, resolution_m
        self.stats = np.zeros(len(TargetStats), dtype=np.int64)
        self.lat = np.zeros(latency_capacity, dtype=np.int64)
        self.t_sent = np.zeros(RING, dtype=np.int64)
        table = [(COMPILED_FAULTS.index(f.kind), f.tick, f.ticks) for f in faults]
        self.faults = np.array(table, dtype=np.int64).reshape(len(table), 3)
        self.lim = fk.limits_array(limits)
        self.rx = np.zeros(2048, dtype=np.uint8)
        self.tx = np.zeros(fk.SENSOR_SIZE, dtype=np.uint8)
        self.src = np.zeros(SOCKADDR_BYTES, dtype=np.uint8)
        self.srclen = np.zeros(1, dtype=np.uint32)
        self.peer = np.zeros(SOCKADDR_BYTES, dtype=np.uint8)
        self.pfd = np.array([sock.fileno(), POLLIN], dtype=np.int32)
        self.keys = np.zeros((2, 2 * fk.CTX_BYTES), dtype=np.uint8)
        self.keys[0] = fk.hmac_key(key)
        self.ctx, self.dig = fk.scratch()
        self.ts = np.zeros(2, dtype=np.int64)
        self.compile_s = self._compile()

    def _args(self) -> tuple:
        return (self.cfg, self.st, self.out, self.stats, self.lat, self.t_sent, self.faults, self.lim,
                self.rx, self.tx, self.src, self.srclen, self.peer, self.pfd, self.keys, self.ctx, self.dig,
                self.ts, *self.rig.kernel_arrays())

    def _compile(self) -> float:
        t0 = perf_counter()
        self.st[TargetState.STOP] = 1  # returns at once: this call only compiles
        serve_session(*self._args())
        self.st[:] = 0
        return perf_counter() - t0

    # -- sessions --------------------------------------------------------------------------------
    def new_session(self, session: int, session_key: bytes, peer: tuple) -> None:
        """A session for ``peer`` starts at tick 0 (the rig reset already): disarmed, its y[0] sent
        first when the kernel runs."""
        n_lat = self.st[TargetState.N_LAT]  # the latencies of every session are kept
        self.st[:] = 0
        self.st[TargetState.N_LAT] = n_lat
        self.out[TargetOut.U_F] = self.out[TargetOut.U_C] = 0.0
        self.st[TargetState.SESSION] = session
        self.st[TargetState.SENT_TICK] = self.st[TargetState.LAT_TICK] = -1
        self.st[TargetState.LAST_HEARD] = py_monotonic_ns()
        self.st[TargetState.SEND_NOW] = 1
        self.keys[1] = fk.hmac_key(session_key)
        buf, n = sockaddr(peer, self._family)
        self.peer[:] = buf
        self.cfg[TargetCfg.PEER_LEN] = 8 if self._family == socket.AF_INET else n
        self.cfg[TargetCfg.PEER_SOCKLEN] = 16 if self._family == socket.AF_INET else n

    def disarm(self) -> None:
        """Outputs to 0 V, disarmed (the host gone, the emulator stopped)."""
        self.st[TargetState.ARMED] = 0
        self.out[TargetOut.U_F] = self.out[TargetOut.U_C] = 0.0

    def run(self, stop: threading.Event, t_end: float = float("inf")) -> int:
        """Run :func:`serve_session` in a worker thread (nogil) until it returns an event; the
        calling thread sets its STOP slot when ``stop`` is set or ``perf_counter()`` passes ``t_end``."""
        result: list = []

        def work() -> None:
            try:
                result.append(serve_session(*self._args()))
            except BaseException as e:  # handed to the caller
                result.append(e)

        self.st[TargetState.STOP] = 0
        th = threading.Thread(target=work, name="dsa-mj-target", daemon=True)
        th.start()
        while th.is_alive():
            th.join(0.005)
            if stop.is_set() or perf_counter() > t_end:
                self.st[TargetState.STOP] = 1
        if isinstance(result[0], BaseException):
            raise result[0]
        return int(result[0])

    # -- what the Python side reads ------------------------------------------------------------
    def reset_datagram(self) -> tuple[memoryview, int, tuple]:
        """(buffer, bytes, source address) of the RESET that ended a run with EV_RESET."""
        return memoryview(self.rx), int(self.st[TargetState.RX_N]), address(self.src)

    def latencies_ns(self) -> np.ndarray:
        """The target's latencies y[n] sent -> u[n] received (on time or late), ns, every session's."""
        return self.lat[: int(self.st[TargetState.N_LAT])]

    @property
    def applied(self) -> tuple[float, float]:
        """(u_f, u_c) output now, V."""
        return float(self.out[TargetOut.U_F]), float(self.out[TargetOut.U_C])

    @property
    def armed(self) -> bool:
        return bool(self.st[TargetState.ARMED])

    @property
    def status(self) -> int:
        return int(self.st[TargetState.STATUS])

    @property
    def tick(self) -> int:
        return int(self.st[TargetState.TICK])

    def live(self, timeout_s: float) -> bool:
        """The session's host may still be driving the rig: its last frame no DISARM, and heard
        from within ``timeout_s``."""
        if self.st[TargetState.RELEASED]:
            return False
        return py_monotonic_ns() - int(self.st[TargetState.LAST_HEARD]) <= timeout_s * 1e9
