"""The emulator's compiled wallclock mode: the emulated target keeps its 20 kHz clock itself, in one
numba kernel (:func:`serve_session`) that runs a session in a worker thread without the interpreter.

Per tick n (the timing contract, dsa_mj/rig.py; hw/PROTOCOL.md):

1. at t_n = t_0 + n Ts (CLOCK_MONOTONIC, busy-polling the socket until then) y[n] is sampled from the
   plant kernel's state, encoded (SENSOR, CRC32) and sent;
2. until t_n + d (the deadline, default ``RigParams.delay_s``; d after y[n] actually left if the
   target's own stall sent it late: the host is not charged with it) the socket is busy-polled
   (``MSG_DONTWAIT``) for the COMMAND answering tick n; each datagram gets the decoder's checks
   (hw/frames_target.py: length, magic, version, type, CRC, ranges), then the session, the peer's
   address and the HMAC tag under the session's key: a malformed or stranger's frame is counted
   (rejected / foreign / unauthenticated) and never holds off the host timeout. A command is judged
   by when it arrived (the kernel's receive stamp, hw.realtime.arrival_ns): one the target read
   after the deadline because its own thread stalled, but that arrived in time, is applied
   (``late_read``), as a hardware target that stamps arrivals would;
3. the command (flags ARM / DISARM / REHOME, the values clipped to the DAC range) or, past the
   deadline, a miss (the previous output held; ``miss_limit`` misses in a row zero it: WATCHDOG) is
   applied and the plant kernel advances one tick (:func:`dsa_mj.sim.linear_rig.linear_step`, which
   models the command delay d itself);
4. the target's own latency (y[n] sent -> its command arrived, on time or late) goes into an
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

The kernels call libc, zlib and libcrypto by symbol name (hw/ccall.py), so numba caches them: they
compile once per install, when a :class:`TargetLoop` is first built, before anything is served.
The kernel and its array layouts: hw/target_kernel.py.
"""

from __future__ import annotations

import socket
import struct
import threading
from dataclasses import dataclass, field
from time import monotonic_ns as py_monotonic_ns
from time import perf_counter

import numpy as np

from dsa_mj.sim.linear_rig import LinearRig
from hw import frames_kernel as fk
from hw import frames_target as ft
from hw.faults import Fault
from hw.protocol import FrameLimits, Mode, Reject
from hw.realtime import POLLIN, SOCKADDR_BYTES, enable_rx_stamps
from hw.target_kernel import (
    COMPILED_FAULTS,
    RING,
    TargetCfg,
    TargetOut,
    TargetState,
    TargetStats,
    serve_session,
)

ENGINES = ("auto", "compiled", "python")  #: the emulator's wallclock engines
#: the calling thread's wait between looks at the stop event and the end time while the kernel runs, s
#: (the kernel's own events end the wait at once)
LOOK_S = 0.05


@dataclass
class EmulatorStats:
    """Counters of the target's side (over all sessions)."""

    sessions: int = 0  #: RESETs served
    ticks: int = 0  #: rig steps
    commands: int = 0  #: commands applied on time
    missed: int = 0  #: ticks whose command missed (held or zero)
    stale: int = 0  #: commands for another tick, or late ones (discarded)
    foreign: int = 0  #: valid frames from another peer or session (ignored)
    rejected: dict[Reject, int] = field(default_factory=dict)  #: malformed datagrams per reason
    overruns: int = 0  #: wallclock: ticks that started late (the previous tick's work ended after t_n)
    reanchored: int = 0  #: wallclock: ticks more than a whole tick late (the clock re-anchored)
    #: wallclock, compiled: commands read after the deadline (the target's thread stalled) that had
    #: arrived before it (the socket's arrival stamp): applied, as a rig's hardware would
    late_read: int = 0
    link_watchdog: int = 0  #: lockstep: outputs zeroed because the host went silent
    reset_refused: int = 0  #: RESETs from another address while a session was live (ignored)
    reset_repeated: int = 0  #: RESETs of a session id already served (a copy or a replay: ignored)
    unauthenticated: int = 0  #: RESETs and the session's COMMANDs not tagged with the key (refused)
    out_of_range: int = 0  #: positions no count could report (off the frames' range): lock lost


def pick_engine(mode: Mode, engine: str, rig, faults) -> str:
    """"compiled" or "python" for an emulator in ``mode`` asked for ``engine`` (one of ENGINES);
    ValueError (one line) for what cannot be: a compiled lockstep, or a rig or fault it cannot serve."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; choose {', '.join(map(repr, ENGINES))}")
    if mode is not Mode.WALLCLOCK:
        if engine == "compiled":
            raise ValueError("the compiled engine is the wallclock mode's: lockstep runs on the python "
                             "engine")
        return "python"
    why = unsupported(rig, faults)
    if engine == "compiled" and why:
        raise ValueError(f"{why}: the python engine (engine='python', --engine python) serves it")
    return "python" if engine == "python" or why else "compiled"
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
        self.cfg[TargetCfg.STAMPED] = int(enable_rx_stamps(sock))  # commands judged by their arrival
        self.st = np.zeros(len(TargetState), dtype=np.int64)
        self.out = np.zeros(len(TargetOut), dtype=np.float64)
        self.out[TargetOut.DAC_MAX], self.out[TargetOut.RES] = dac_max_V, resolution_m
        self.stats = np.zeros(len(TargetStats), dtype=np.int64)
        self.lat = np.zeros(latency_capacity, dtype=np.int64)
        self.t_sent = np.zeros(RING, dtype=np.int64)
        table = [(COMPILED_FAULTS.index(f.kind), f.tick, f.ticks) for f in faults]
        self.faults = np.array(table, dtype=np.int64).reshape(len(table), 3)
        self.lim = ft.limits_array(limits)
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

    def kernel_args(self) -> tuple:
        """The arguments of :func:`serve_session` for this target, in its order."""
        return (self.cfg, self.st, self.out, self.stats, self.lat, self.t_sent, self.faults, self.lim,
                self.rx, self.tx, self.src, self.srclen, self.peer, self.pfd, self.keys, self.ctx, self.dig,
                self.ts, *self.rig.kernel_arrays())

    def _compile(self) -> float:
        t0 = perf_counter()
        self.st[TargetState.STOP] = 1  # returns at once: this call only compiles
        serve_session(*self.kernel_args())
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
                result.append(serve_session(*self.kernel_args()))
            except BaseException as e:  # handed to the caller
                result.append(e)

        self.st[TargetState.STOP] = 0
        th = threading.Thread(target=work, name="dsa-mj-target", daemon=True)
        th.start()
        try:
            while th.is_alive():
                th.join(LOOK_S)  # blocks: its wake-ups would be stalls of the target's clock
                if stop.is_set() or perf_counter() > t_end:
                    self.st[TargetState.STOP] = 1
        finally:  # an interrupt (or any error) here: the kernel stops before the caller disarms
            if th.is_alive():
                self.st[TargetState.STOP] = 1
                th.join()
        if isinstance(result[0], BaseException):
            raise result[0]
        return int(result[0])

    def request_stop(self) -> None:
        """From any thread: the running kernel returns EV_STOP within its tick (as ``stop`` being set
        in :meth:`run`, without waiting for its next look)."""
        self.st[TargetState.STOP] = 1

    # -- what the Python side reads ------------------------------------------------------------
    def reset_datagram(self) -> tuple[memoryview, int, tuple]:
        """(buffer, bytes, source address) of the RESET that ended a run with EV_RESET."""
        return memoryview(self.rx), int(self.st[TargetState.RX_N]), address(self.src)

    def snapshot(self, py: EmulatorStats) -> EmulatorStats:
        """The emulator's counters: the Python side's ``py`` (idle waits, RESETs) and the kernel's."""
        k = self.stats
        rejected = {r: py.rejected.get(r, 0) + int(k[TargetStats[f"REJ_{r.name}"]]) for r in Reject}
        return EmulatorStats(
            sessions=py.sessions, ticks=int(k[TargetStats.TICKS]), commands=int(k[TargetStats.COMMANDS]),
            missed=int(k[TargetStats.MISSED]), stale=int(k[TargetStats.STALE]),
            foreign=py.foreign + int(k[TargetStats.FOREIGN]), rejected=rejected,
            overruns=int(k[TargetStats.OVERRUNS]), reanchored=int(k[TargetStats.REANCHORED]),
            late_read=int(k[TargetStats.LATE_READ]),
            reset_refused=py.reset_refused, reset_repeated=py.reset_repeated,
            unauthenticated=py.unauthenticated + int(k[TargetStats.UNAUTHENTICATED]),
            out_of_range=int(k[TargetStats.OUT_OF_RANGE]))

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
