"""The compiled target's kernel, :func:`serve_session`, and the layouts of its arrays (Slots): what
hw/target_loop.py runs in a worker thread for the emulator's compiled wallclock engine (its docstring
tells the tick). Each part mirrors the Python engine's method of the same name in hw/emulator.py.

The kernels call libc, zlib and libcrypto by symbol name (hw/ccall.py), so numba caches them: they
compile once per install, when the first :class:`hw.target_loop.TargetLoop` is built.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsa_mj.kernels.slots import Slots
from dsa_mj.sim.linear_rig import LinearState, linear_at_end_stop, linear_rehome, linear_step
from hw import frames_kernel as fk
from hw import frames_target as ft
from hw.ccall import flush_stale
from hw.faults import FaultKind
from hw.protocol import CommandFlag, FrameType, Status
from hw.realtime import MSG_DONTWAIT, SOCKADDR_BYTES, arrival_ns, c_poll, c_recvfrom, c_sendto, monotonic_ns

#: the fault kinds the compiled loop applies, by their code in the kernel's fault table
COMPILED_FAULTS = (FaultKind.DROP, FaultKind.LATE, FaultKind.DUPLICATE, FaultKind.LOCK_LOSS,
                   FaultKind.STUCK_SENSOR, FaultKind.SILENT, FaultKind.AMP_FAULT)
K_DROP, K_LATE, K_DUPLICATE, K_LOCK_LOSS, K_STUCK, K_SILENT, K_AMP = range(len(COMPILED_FAULTS))
RING = 64  #: sensor frames whose send time is kept, to time late answers too
IDLE_POLL_MS = 10  #: poll(2) timeout before the clock runs (the stop flag is checked between)

EV_STOP, EV_RESET, EV_HOST_GONE = 1, 2, 3  #: why serve_session returned
_R_NONE, _R_CMD, _R_LATE, _R_BAD, _R_RESET, _R_EMPTY = 0, 1, 2, 3, 4, 5
_PH_WAIT_TICK, _PH_WAIT_CMD = 0, 1

_ARM, _DISARM, _REHOME = int(CommandFlag.ARM), int(CommandFlag.DISARM), int(CommandFlag.REHOME)
_LOCK_F, _LOCK_C, _STROKE_SWITCH, _AMP_FAULT = (int(Status.LOCK_F), int(Status.LOCK_C),
                                                 int(Status.STROKE_SWITCH), int(Status.AMP_FAULT))
_ARMED, _ZEROED, _CMD_MISSED, _WATCHDOG = (int(Status.ARMED), int(Status.OUTPUTS_ZEROED),
                                           int(Status.CMD_MISSED), int(Status.WATCHDOG))
_ACCEPT = ft.type_mask((FrameType.COMMAND, FrameType.RESET))


class TargetCfg(Slots):
    """The compiled target's configuration (int64 array ``cfg``)."""

    FD = "the socket's file descriptor"
    TS_NS = "Ts, ns"
    DEADLINE_NS = "the command deadline after y[n] left, ns"
    MISS_LIMIT = "consecutive misses that zero the outputs"
    SESSION_TIMEOUT_NS = "no valid frame of the session for this long: the host is gone, ns"
    PEER_LEN = "bytes of the peer's sockaddr compared (8: IPv4 family, port, address; 28: IPv6)"
    PEER_SOCKLEN = "the peer's sockaddr length for sendto (16: IPv4; 28: IPv6)"
    STAMPED = "1: the socket stamps each datagram's arrival: a command is judged by when it arrived"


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
    ARRIVED = "when the command last read arrived, ns (CLOCK_MONOTONIC; when it was read, unstamped)"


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
    LATE_READ = "commands the target read after the deadline that had arrived before it: applied"
    REJ_LENGTH = "malformed datagrams: length"
    REJ_MAGIC = "malformed datagrams: magic"
    REJ_VERSION = "malformed datagrams: version"
    REJ_TYPE = "malformed datagrams: type"
    REJ_CRC = "malformed datagrams: crc"
    REJ_FLAGS = "malformed datagrams: flags"
    REJ_VALUE = "malformed datagrams: value"


assert [m.name for m in TargetStats][-len(ft.REJECTS):] == [f"REJ_{r.name}" for r in ft.REJECTS]
_REJ0 = int(TargetStats.REJ_LENGTH)


# -- the kernel's parts --------------------------------------------------------------------------
@njit(nogil=True, cache=True)
def _disarm(st, out):
    st[TargetState.ARMED] = 0
    out[TargetOut.U_F] = out[TargetOut.U_C] = 0.0


@njit(nogil=True, cache=True)
def _active(faults, i, n):
    kind, t0, nt = faults[i, 0], faults[i, 1], faults[i, 2]
    if kind == K_LOCK_LOSS or kind == K_SILENT or nt == 0:
        return n >= t0
    return t0 <= n < t0 + nt


@njit(nogil=True, cache=True)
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


@njit(nogil=True, cache=True)
def _counts(y, res, lim, stats):
    """(ok, counts) of a position y (m): not ok when no count can report it (Emulator._counts)."""
    c = np.rint(y / res)
    if not (lim[2] <= c <= lim[3]):  # NaN fails too
        stats[TargetStats.OUT_OF_RANGE] += 1
        return False, 0
    return True, np.int64(c)


@njit(nogil=True, cache=True)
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
    ft.encode_sensor(tx, st[TargetState.SESSION], st[TargetState.TICK], cf, st[TargetState.COUNTS_C],
                     out[TargetOut.U_F], out[TargetOut.U_C], s, st[TargetState.MISSED_RUN],
                     st[TargetState.MISSED_TOTAL], st[TargetState.REJECTED_TOTAL])


@njit(nogil=True, cache=True)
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
        c_sendto(cfg[TargetCfg.FD], tx, fk.SENSOR_SIZE, 0, peer, plen)


@njit(nogil=True, cache=True)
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


@njit(nogil=True, cache=True)
def _same_peer(src, srclen, peer, n):
    if srclen < n:
        return False
    for i in range(n):
        if src[i] != peer[i]:
            return False
    return True


@njit(nogil=True, cache=True)
def _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts):
    """Read and judge one datagram (Emulator._receive): _R_CMD (the command for this tick is in
    CMD_*; when it arrived in ARRIVED), _R_LATE, _R_BAD (malformed, from the peer), _R_RESET (an
    authentic RESET in rx), _R_NONE (ignored), _R_EMPTY (nothing queued)."""
    srclen[0] = SOCKADDR_BYTES
    n = c_recvfrom(cfg[TargetCfg.FD], rx, rx.size, MSG_DONTWAIT, src, srclen)
    if n < 0:
        return _R_EMPTY
    t = ft.check_frame(rx, n, _ACCEPT, lim)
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
    arrived = now
    if cfg[TargetCfg.STAMPED]:  # a stamp before y[n] left (a step of the real-time clock): not trusted
        stamp = arrival_ns(cfg[TargetCfg.FD], ts, now)
        if stamp >= t_sent[st[TargetState.SENT_TICK] % RING]:
            arrived = stamp
    st[TargetState.ARRIVED] = arrived
    tick = fk.rd_i64(rx, fk.C_TICK)
    if st[TargetState.RUNNING] and st[TargetState.LAT_TICK] < tick <= st[TargetState.SENT_TICK] < tick + RING:
        st[TargetState.LAT_TICK] = tick  # the round trip of the frame it answers, once per tick
        k = st[TargetState.N_LAT]
        if k < lat.size:
            lat[k] = arrived - t_sent[tick % RING]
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


@njit(nogil=True, cache=True)
def serve_session(cfg, st, out, stats, lat, t_sent, faults, lim, rx, tx, src, srclen, peer, pfd, keys,
                  ctx, dig, ts, m, p, x, rng):
    """Serve the live session until an event (EV_STOP, EV_RESET, EV_HOST_GONE; module docstring).
    ``keys``: uint8[2, 256], the rig's HMAC key then the session's (hw.frames_kernel.hmac_key);
    m, p, x, rng: the LinearRig's kernel arrays."""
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
            if c_poll(pfd, 1, IDLE_POLL_MS) <= 0:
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
        # the deadline: d after y[n] was due, or after it left if the target's own stall sent it late
        # (a rig's hardware sends on time: the host is not charged with the target's lateness)
        t_dl = t_n + dl
        if not st[TargetState.LATE] and st[TargetState.SENT_TICK] == st[TargetState.TICK]:
            t_dl = max(t_dl, t_sent[st[TargetState.TICK] % RING] + dl)
        if now < t_dl:
            r = _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts)
            if r == _R_RESET:
                return EV_RESET
            if r != _R_CMD:
                continue
            cmd = True
        elif cfg[TargetCfg.STAMPED] and st[TargetState.AWAITING] and now < t_n + ts_ns:
            # past the deadline, and the target was not looking (its thread stalled): what is queued
            # is judged by when it arrived, as a rig's hardware stamps it (read until the next tick
            # is due at most: a stream of other datagrams does not hold the clock)
            r = _receive(cfg, st, out, stats, lat, t_sent, lim, rx, src, srclen, peer, keys, ctx, dig, ts)
            if r == _R_RESET:
                return EV_RESET
            if r == _R_CMD:
                if st[TargetState.ARRIVED] <= t_dl:
                    cmd = True
                    stats[TargetStats.LATE_READ] += 1
                else:
                    stats[TargetStats.STALE] += 1  # it came late: a miss
            elif r != _R_EMPTY:
                continue  # something else was queued before it: read on
        _advance(cfg, st, out, stats, faults, lim, tx, cmd, m, p, x, rng)
        st[TargetState.PHASE] = _PH_WAIT_TICK
        if monotonic_ns(ts) > st[TargetState.T0] + st[TargetState.TICK] * ts_ns:
            stats[TargetStats.OVERRUNS] += 1  # this tick's work ended after the next one's start


flush_stale(vars(), "target_kernel.inlined.sha256")  # the cached kernels match the sources they compile in
