"""The floor: the round trip this host's OS and loopback allow a 20 kHz loop, with no Python in it.

Two compiled (numba, nogil) loops talk over loopback UDP (connected sockets on 127.0.0.1), with
frames of the protocol's sizes (hw/protocol.py ``SIZE``):

* the **target** sends a SENSOR-sized frame (72 B) every ``1 / fs`` on its own clock (busy-waiting
  on CLOCK_MONOTONIC), as the rig's target does in wallclock mode, and busy-polls for the answers in
  between; a tick that starts more than a whole period late is an *overrun* and re-anchors its clock
  (as hw/emulator.py does);
* the **host** answers each with a COMMAND-sized frame (60 B) as soon as it arrives (busy-polling
  ``recv(MSG_DONTWAIT)``): nothing between receive and send, so the round trip is what no loop on
  this machine can beat.

The target runs in a thread of the calling process (its scheduling set for that thread only), the
host in a spawned process. With >= 2 CPUs each is pinned to a CPU of its own (by default the last
two this process may use), and each asks for SCHED_FIFO (hw/realtime.py; the host process also for
mlockall, the target's arrays are touched before the loop). The round trip of tick k is the
target's receive time of answer k minus its send time of frame k.

    rt = measure_round_trip(10.0)            # -> RoundTrip; rt.as_dict() for JSON
    rt.on_time_fraction(25e-6), rt.p999_s

No compiler is needed at install time: the kernels compile when first called and are cached (the C
library is called by symbol name, hw/ccall.py).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import socket
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hw.ccall import flush_stale
from hw.protocol import SIZE, FrameType
from hw.realtime import (
    MSG_DONTWAIT,
    arrival_ns,
    c_recv,
    c_send,
    enable_rx_stamps,
    monotonic_ns,
    release_realtime,
    request_realtime,
    timespec,
)

SENSOR_SIZE = SIZE[FrameType.SENSOR]  #: target -> host frame, bytes (72)
COMMAND_SIZE = SIZE[FrameType.COMMAND]  #: host -> target answer, bytes (60)
TICK_AT = 12  #: byte offset of the tick (u64, little-endian) in both frames: right after the header
#: at 20 kHz: the command deadline (Ts / 2, the emulator's default) and the wallclock studies' (0.9 Ts);
#: dsa_mj/cli/check_host.py derives both from the rig's fs
DEFAULT_DEADLINES_S = (25e-6, 45e-6)
WARMUP_S = 0.1  #: ticks sent before the measured ones (both loops running, caches warm), s
DRAIN_S = 0.05  #: after the last tick, how long the target waits for the last answers, s
STARTUP_TIMEOUT_S = 120.0  #: the host process's start (interpreter, numba, compile) at most, s
HOST_GRACE_S = 5.0  #: the host's loop ends by itself after this long without a frame (no stop frame came), s


@njit(nogil=True, cache=True)
def _target_loop(fd, period_ns, tx, rx, sent, rtt, start_late, ctl, ts):
    """Send ``len(sent)`` frames every ``period_ns`` (the tick at TICK_AT), poll for answers in
    between and for DRAIN_S after the last (ctl[0]: frames sent so far; ctl[1] != 0 from another
    thread: stop after this tick); fill sent[k] (send time, ns), rtt[k] (answer k's arrival, the
    socket's receive stamp, - sent[k], ns; -1: no answer), start_late[k] (send time - due time, ns;
    more than a period: an overrun, and the clock re-anchors). Returns the number of failed sends."""
    n = sent.shape[0]
    rx_cap = rx.shape[0]
    answered = 0
    send_errors = 0
    due = monotonic_ns(ts) + period_ns
    k = 0
    drain_end = np.int64(0)
    while True:
        now = monotonic_ns(ts)
        if k < n and now >= due:  # the tick is due: send frame k
            start_late[k] = now - due
            t = np.uint64(k)
            for b in range(8):
                tx[TICK_AT + b] = np.uint8((t >> np.uint64(8 * b)) & np.uint64(0xFF))
            t_send = monotonic_ns(ts)
            if c_send(fd, tx, tx.shape[0], 0) != tx.shape[0]:
                send_errors += 1
            sent[k] = t_send
            k += 1
            ctl[0] = k
            if ctl[1] != 0:
                break
            if now - due > period_ns:  # more than a whole tick late: an overrun, re-anchor the clock
                due = now + period_ns
            else:
                due += period_ns
            if k == n:
                drain_end = monotonic_ns(ts) + np.int64(DRAIN_S * 1e9)
            continue
        if k == n and (answered == n or now > drain_end):
            break
        m = c_recv(fd, rx, rx_cap, MSG_DONTWAIT)
        if m == COMMAND_SIZE:
            t_rx = arrival_ns(fd, ts, monotonic_ns(ts))  # when it arrived (as the emulator judges it)
            tick = np.uint64(0)
            for b in range(8):
                tick |= np.uint64(rx[TICK_AT + b]) << np.uint64(8 * b)
            if tick < np.uint64(k):
                i = np.int64(tick)
                if rtt[i] < 0:
                    rtt[i] = t_rx - sent[i]
                    answered += 1
    return send_errors


@njit(nogil=True, cache=True)
def _host_loop(fd, silence_ns, rx, tx, ts):
    """Answer every SENSOR-sized frame with a COMMAND-sized one carrying its tick, at once; return
    (answers sent, 1 when the loop ended after ``silence_ns`` without a datagram instead of at the
    target's stop datagram)."""
    rx_cap = rx.shape[0]
    answers = 0
    last = monotonic_ns(ts)
    while True:
        m = c_recv(fd, rx, rx_cap, MSG_DONTWAIT)
        if m == SENSOR_SIZE:
            for b in range(8):
                tx[TICK_AT + b] = rx[TICK_AT + b]
            c_send(fd, tx, tx.shape[0], 0)
            answers += 1
            last = monotonic_ns(ts)
        elif m > 0:
            return answers, 0
        elif monotonic_ns(ts) - last > silence_ns:
            return answers, 1


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _host_process(conn, target_port: int, cpu: int | None, fifo: bool) -> None:
    """The host: compile, bind, get its scheduling, send the port, wait for "go", answer until the
    stop datagram (or HOST_GRACE_S without a frame), send back (answers, timed_out, scheduling)."""
    rx, tx, ts = np.zeros(256, dtype=np.uint8), np.zeros(COMMAND_SIZE, dtype=np.uint8), timespec()
    with _udp_socket() as s:
        s.connect(("127.0.0.1", target_port))
        _host_loop(s.fileno(), 0, rx, tx, ts)  # compiles it (returns at once: the end is long past)
        # scheduling before the handshake (mlockall of a process with numba loaded takes a while)
        sched = request_realtime(cpu=cpu).as_dict() if fifo else _not_asked(cpu)
        try:
            conn.send(s.getsockname()[1])
            try:
                if conn.recv() != "go":
                    return
            except EOFError:  # the target's process is gone
                return
            answers, timed_out = _host_loop(s.fileno(), int(HOST_GRACE_S * 1e9), rx, tx, ts)
        finally:
            release_realtime()
    try:
        conn.send((int(answers), bool(timed_out), sched))
    except OSError:  # the target's process stopped listening (an interrupt): nobody to tell
        pass


def _not_asked(cpu: int | None) -> dict[str, str]:
    """The scheduling of a loop that asks for no real-time priority: only its CPU, if any."""
    pinned = "not asked"
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            pinned = f"ok (cpu {cpu})"
        except OSError as e:
            pinned = f"not permitted ({e.strerror or e})"
    return {"sched_fifo": "not asked", "mlockall": "not asked", "cpu": pinned}


def _stop_host(sock: socket.socket) -> None:
    """Send the host's loop its stop datagram (1 byte), if the socket is connected."""
    try:
        sock.send(b"\0")
    except OSError:  # not connected yet, or the host is gone
        pass


def default_cpus() -> tuple[int, int] | None:
    """(target CPU, host CPU): the last two CPUs this process may run on; None with fewer than 2."""
    allowed = sorted(os.sched_getaffinity(0))
    return (allowed[-2], allowed[-1]) if len(allowed) >= 2 else None


@dataclass(frozen=True)
class RoundTrip:
    """One loopback round-trip measurement (times in s; percentiles over the answered ticks)."""

    seconds: float  #: measured span asked for (ticks = seconds * fs), s
    fs_hz: float  #: the target's tick rate
    ticks: int  #: frames the target sent (after the warm-up)
    answered: int  #: of those, answered (an answer later than DRAIN_S after the last tick is lost)
    median_s: float
    p99_s: float
    p999_s: float
    max_s: float
    #: (deadline_s, fraction of ticks answered within it): a lost answer counts as late
    on_time: tuple[tuple[float, float], ...]
    overruns: int  #: target ticks that started more than a whole period late (its own clock slipped)
    start_late_p999_s: float  #: the target's own send jitter (send time - due time), p99.9
    send_errors: int  #: frames the target failed to send (the host process gone: every answer lost)
    cpus: tuple[int, int] | None  #: (target, host) CPUs, or None: not pinned (fewer than 2 CPUs)
    target_scheduling: dict[str, str] = field(default_factory=dict)  #: hw.realtime.Scheduling.as_dict()
    host_scheduling: dict[str, str] = field(default_factory=dict)

    @property
    def lost(self) -> int:
        return self.ticks - self.answered

    def on_time_fraction(self, deadline_s: float) -> float:
        """Fraction of ticks answered within ``deadline_s`` (one of the measured deadlines)."""
        for d, f in self.on_time:
            if math.isclose(d, deadline_s, rel_tol=1e-9):
                return f
        raise KeyError(f"deadline {deadline_s * 1e6:g} us was not measured "
                       f"(measured: {', '.join(f'{d * 1e6:g} us' for d, _ in self.on_time)})")

    def late_fraction(self, deadline_s: float) -> float:
        """Fraction of ticks not answered within ``deadline_s``."""
        return 1.0 - self.on_time_fraction(deadline_s)

    def as_dict(self) -> dict:
        """JSON-ready: every field, ``on_time`` as [{"deadline_s", "fraction"}], plus ``lost``; a
        percentile of no answers is None."""
        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {"seconds": self.seconds, "fs_hz": self.fs_hz, "ticks": self.ticks, "answered": self.answered,
                "lost": self.lost, "median_s": finite(self.median_s), "p99_s": finite(self.p99_s),
                "p999_s": finite(self.p999_s), "max_s": finite(self.max_s),
                "on_time": [{"deadline_s": d, "fraction": f} for d, f in self.on_time],
                "overruns": self.overruns, "start_late_p999_s": finite(self.start_late_p999_s),
                "send_errors": self.send_errors,
                "cpus": list(self.cpus) if self.cpus is not None else None,
                "target_scheduling": dict(self.target_scheduling),
                "host_scheduling": dict(self.host_scheduling)}

    def summary(self) -> str:
        """One line: "round trip median 11.0 us, p99 27.0 us, p99.9 44.0 us, max 1.20 ms; within
        25 us: 98.60 %, ..."."""
        def us(v: float) -> str:
            if not math.isfinite(v):
                return "n/a"
            return f"{v * 1e3:.2f} ms" if v >= 1e-3 else f"{v * 1e6:.1f} us"

        within = ", ".join(f"within {d * 1e6:g} us: {100 * f:.2f} %" for d, f in self.on_time)
        return (f"round trip median {us(self.median_s)}, p99 {us(self.p99_s)}, p99.9 {us(self.p999_s)}, "
                f"max {us(self.max_s)}; {within}; {self.ticks} ticks, {self.lost} lost, "
                f"{self.overruns} target overruns")


def summarize(rtt_ns: np.ndarray, start_late_ns: np.ndarray, *, seconds: float, fs_hz: float,
              deadlines_s: Sequence[float], overruns: int, send_errors: int = 0,
              cpus: tuple[int, int] | None = None,
              target_scheduling: dict[str, str] | None = None,
              host_scheduling: dict[str, str] | None = None) -> RoundTrip:
    """The :class:`RoundTrip` of per-tick round trips ``rtt_ns`` (-1: no answer) and the target's
    send lateness ``start_late_ns`` (ns)."""
    rtt_ns = np.asarray(rtt_ns, dtype=np.int64)
    ok = rtt_ns[rtt_ns >= 0] * 1e-9
    n = int(rtt_ns.size)
    if ok.size:
        med, p99, p999 = (float(v) for v in np.quantile(ok, (0.5, 0.99, 0.999)))
        peak = float(ok.max())
    else:
        med = p99 = p999 = peak = math.nan
    on_time = tuple((float(d), float(np.count_nonzero(ok <= d)) / n if n else 0.0) for d in deadlines_s)
    late = np.asarray(start_late_ns, dtype=np.int64)
    late_p999 = float(np.quantile(late, 0.999)) * 1e-9 if late.size else math.nan
    return RoundTrip(seconds=float(seconds), fs_hz=float(fs_hz), ticks=n, answered=int(ok.size),
                     median_s=med, p99_s=p99, p999_s=p999, max_s=peak, on_time=on_time,
                     overruns=int(overruns), start_late_p999_s=late_p999, send_errors=int(send_errors),
                     cpus=cpus,
                     target_scheduling=dict(target_scheduling or {}),
                     host_scheduling=dict(host_scheduling or {}))


def measure_round_trip(seconds: float, deadlines_s: Sequence[float] = DEFAULT_DEADLINES_S,
                       cpus: tuple[int, int] | None = None, *, fs_hz: float | None = None,
                       realtime: bool = True,
                       progress: Callable[[float], None] | None = None) -> RoundTrip:
    """Run the ping-pong for ``seconds`` (plus WARMUP_S, not counted) at ``fs_hz`` (default: the
    rig's, models/dsa.xml) and return its :class:`RoundTrip`.

    ``cpus``: (target CPU, host CPU); None: :func:`default_cpus` (not pinned with fewer than 2 CPUs).
    ``realtime``: ask for SCHED_FIFO (and the host's mlockall) where permitted; it is never asked
    for when the two loops share one CPU (two busy-polling SCHED_FIFO loops on one CPU starve each
    other). ``progress(fraction)`` is called from the calling thread about twice a second.
    ValueError for a bad ``seconds``, ``deadlines_s``, ``fs_hz`` or ``cpus``; RuntimeError when the
    host process does not start."""
    if not (isinstance(seconds, int | float) and 0 < seconds < math.inf):
        raise ValueError(f"seconds must be a finite number > 0, got {seconds!r}")
    deadlines = tuple(float(d) for d in deadlines_s)
    if not deadlines or not all(0 < d < math.inf for d in deadlines):
        raise ValueError(f"deadlines must be finite numbers > 0 s, got {deadlines_s!r}")
    if fs_hz is None:
        from dsa_mj.params import RigParams

        fs_hz = RigParams.default().fs_hz
    if not 0 < fs_hz < 1e7:
        raise ValueError(f"fs_hz must be in (0, 1e7) Hz, got {fs_hz!r}")
    allowed = os.sched_getaffinity(0)
    if cpus is None:
        cpus = default_cpus()
    else:
        cpus = (int(cpus[0]), int(cpus[1]))
        if cpus[0] == cpus[1] or not set(cpus) <= allowed:
            raise ValueError(f"cpus must be two different CPUs of {sorted(allowed)}, got {cpus}")
    fifo = realtime and cpus is not None
    period_ns = round(1e9 / fs_hz)
    n_warm = round(WARMUP_S * fs_hz)
    n = n_warm + max(1, round(seconds * fs_hz))

    ctx = multiprocessing.get_context("spawn")
    sock = _udp_socket()
    enable_rx_stamps(sock)
    parent, child = ctx.Pipe()
    host = ctx.Process(target=_host_process, name="dsa-mj pingpong host",
                       args=(child, sock.getsockname()[1], None if cpus is None else cpus[1], fifo),
                       daemon=True)
    host.start()
    child.close()
    try:
        tx, rx = np.zeros(SENSOR_SIZE, dtype=np.uint8), np.zeros(256, dtype=np.uint8)
        sent, rtt = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
        start_late, ctl, ts = np.zeros(n, dtype=np.int64), np.zeros(2, dtype=np.int64), timespec()
        _target_loop(sock.fileno(), period_ns, tx, rx, sent[:0], rtt[:0], start_late[:0], ctl, ts)  # compile
        if not parent.poll(STARTUP_TIMEOUT_S):
            raise RuntimeError(f"the ping-pong host process did not start within {STARTUP_TIMEOUT_S:g} s")
        try:
            sock.connect(("127.0.0.1", parent.recv()))
        except EOFError:
            raise RuntimeError(f"the ping-pong host process died at start (exit code {host.exitcode})") \
                from None
        while True:  # whatever reached the port before it was connected is not an answer
            try:
                sock.recv(256)
            except BlockingIOError:
                break
        out: dict = {}

        def target() -> None:
            target_cpu = None if cpus is None else cpus[0]
            # this thread's own scheduling (Linux: pid 0 is the calling thread); the arrays are
            # touched already, so no mlockall of the calling process
            out["sched"] = (request_realtime(cpu=target_cpu, lock_memory=False).as_dict() if fifo
                            else _not_asked(target_cpu))
            try:
                out["result"] = _target_loop(sock.fileno(), period_ns, tx, rx, sent, rtt, start_late,
                                             ctl, ts)
            finally:
                release_realtime()

        parent.send("go")
        th = threading.Thread(target=target, name="dsa-mj pingpong target", daemon=True)
        th.start()
        try:
            while th.is_alive():
                th.join(0.5)
                if progress is not None and th.is_alive():
                    progress(min(1.0, max(0.0, (int(ctl[0]) - n_warm) / (n - n_warm))))
        except BaseException:  # an interrupt (KeyboardInterrupt) or a failing progress callback
            ctl[1] = 1  # the target stops after its current tick
            th.join()
            raise
        if "result" not in out:
            raise RuntimeError("the ping-pong target loop failed")
        send_errors = int(out["result"])
        _stop_host(sock)
        host_sched: dict[str, str] = {}
        if parent.poll(5.0):
            try:
                _answers, _timed_out, host_sched = parent.recv()
            except EOFError:
                pass
        if progress is not None:
            progress(1.0)
    finally:
        _stop_host(sock)  # again (a datagram may be lost), and on every way out
        sock.close()
        parent.close()
        host.join(5.0)
        if host.is_alive():
            host.terminate()  # our own child, by its handle
            host.join(5.0)
    return summarize(rtt[n_warm:], start_late[n_warm:], seconds=seconds, fs_hz=fs_hz, deadlines_s=deadlines,
                     overruns=int(np.count_nonzero(start_late[n_warm:] > period_ns)), send_errors=send_errors,
                     cpus=cpus,
                     target_scheduling=out["sched"], host_scheduling=host_sched)


flush_stale(vars(), "pingpong.inlined.sha256")  # the cached kernels match the sources they compile in
