"""The rig emulator: serves a Rig behind the frame protocol of hw/PROTOCOL.md, as the lab rig's
real-time target would, so that every hardware path (driver, supervisor, loop) is tested here.

* **lockstep** mode waits for the command of each tick before advancing the rig: deterministic,
  for tests. A host that stays silent for ``link_timeout_s`` of wall time gets the outputs zeroed
  (simulated time does not advance meanwhile).
* **wallclock** mode runs the tick clock at fs in real time (busy-waiting): y[n] leaves at
  t0 + n Ts; a command arriving later than ``deadline_s`` after it (default: the command delay
  d = ``RigParams.delay_s``) is a miss (the previous command is held); ``miss_limit`` consecutive
  misses zero the outputs (Status.WATCHDOG). The clock starts with the host's first command after
  RESET. A session nobody answers for ``session_timeout_s`` ends. Its engine: ``"compiled"``
  (hw/target_loop.py: the whole session in one numba kernel in a worker thread, the target keeping
  20 kHz itself; LinearRig and the faults it supports) or ``"python"`` (any rig, every fault, one
  interpreted pass per tick); ``"auto"`` (the default) picks the compiled one where it can.

In both, only a host holding the rig's key (hw/auth.py) starts a session, arms or commands; others
are refused and counted (``stats.unauthenticated``), and only the live session's valid frames hold
off the host timeouts. The served rig applies u[n] at n Ts + d itself (dsa_mj/rig.py's timing
contract: LinearRig's model carries the delay). Fault injection (:class:`hw.faults.Fault`):
dropped, delayed, duplicated, reordered or corrupt sensor frames, lock loss, a frozen x_f count, a
silent link, an amplifier fault, at given ticks.

The rig: the MuJoCo plant (default) or any Rig (LinearRig); ``dsa-mj rig emulate`` serves one.
"""

from __future__ import annotations

import math
import select
import socket
import threading
from time import perf_counter, perf_counter_ns

import numpy as np

from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, ParametrisedRig
from dsa_mj.sim.linear_rig import LinearRig
from hw.auth import check_key, new_key, new_nonce, session_key
from hw.driver import check_specific_address, resolve
from hw.faults import Fault, FaultInjector, FaultKind
from hw.protocol import (
    DEFAULT_MISS_LIMIT,
    MISS_LIMIT_MAX,
    CommandFlag,
    FrameDecoder,
    FrameEncoder,
    FrameLimits,
    FrameType,
    Mode,
    Status,
    tag_ok,
)
from hw.target_kernel import EV_HOST_GONE, EV_RESET, EV_STOP
from hw.target_loop import ENGINES, EmulatorStats, TargetLoop, pick_engine

# Fault, FaultKind (hw.faults), LinearRig (dsa_mj.sim.linear_rig), EmulatorStats and ENGINES
# (hw.target_loop) are importable from here too.
__all__ = ["ENGINES", "Emulator", "EmulatorStats", "Fault", "FaultKind", "LinearRig"]

DEFAULT_LINK_TIMEOUT_S = 1.0
DEFAULT_SESSION_TIMEOUT_S = 1.0
#: reply latencies kept in wallclock mode (52 s at 20 kHz)
LATENCY_CAPACITY = 1 << 20
_RING = 64  # sensor frames whose send time is kept, to time late answers too
_IDLE_POLL_MS = 50
#: session ids served that a RESET may not start again (a duplicated or replayed RESET)
SESSION_MEMORY = 4096

_ARM, _DISARM, _REHOME = int(CommandFlag.ARM), int(CommandFlag.DISARM), int(CommandFlag.REHOME)
_LOCK_F, _LOCK_C, _STROKE_SWITCH, _AMP_FAULT = (int(Status.LOCK_F), int(Status.LOCK_C),
                                                 int(Status.STROKE_SWITCH), int(Status.AMP_FAULT))
_ARMED, _ZEROED, _CMD_MISSED, _WATCHDOG = (int(Status.ARMED), int(Status.OUTPUTS_ZEROED),
                                           int(Status.CMD_MISSED), int(Status.WATCHDOG))

# -- the emulator --------------------------------------------------------------------------------
_CMD, _LATE, _BAD, _RESET = "cmd", "late", "bad", "reset"


class Emulator:
    """Serves ``rig`` (default: the MuJoCo plant with RigParams.default() and ``seed``) on
    ``host:port`` (port 0: any free port, see ``address``) in ``mode`` 'lockstep' or 'wallclock'.

    Threaded use (tests)::

        with Emulator(LinearRig(), host="127.0.0.1", port=0) as em:
            rig = UdpRig(*em.address, key=em.key, allow_arm=True)

    ``vary_trials``: session k runs the rig's ``trial`` k (Plant: new noise, as a lab rig's moves).
    Blocking use: ``em.serve(stop_event)``. ``key``: the rig's key (hw/auth.py; default: a fresh one,
    ``em.key``): only a host holding it starts a session, arms or commands. The socket is bound at
    construction, to ``host`` only (a wildcard address is refused). ``applied``/``armed``/``status``
    show the target's state.
    """

    def __init__(self, rig=None, host: str = "127.0.0.1", port: int = 0, mode: str | Mode = "lockstep",
                 faults: tuple[Fault, ...] | list[Fault] = (), *, seed: int = 0,
                 miss_limit: int = DEFAULT_MISS_LIMIT, deadline_s: float | None = None,
                 link_timeout_s: float = DEFAULT_LINK_TIMEOUT_S,
                 session_timeout_s: float = DEFAULT_SESSION_TIMEOUT_S, key: bytes | None = None,
                 engine: str = "auto", vary_trials: bool = False):
        self.mode = Mode.parse(mode)
        self.vary_trials = vary_trials
        self.key = new_key() if key is None else check_key(key)
        self._session_key = b""
        if not 1 <= miss_limit <= MISS_LIMIT_MAX:
            raise ValueError(f"miss_limit = {miss_limit} must be in 1..{MISS_LIMIT_MAX}")
        for name, v in (("link_timeout_s", link_timeout_s), ("session_timeout_s", session_timeout_s)):
            if not 0 < v < math.inf:
                raise ValueError(f"{name} = {v!r} s must be a positive number")
        self._injector = FaultInjector(faults, seed)
        self.faults: tuple[Fault, ...] = self._injector.faults
        if rig is None:
            from dsa_mj.sim.plant import Plant  # the only place hw/ touches MuJoCo

            rig = Plant(RigParams.default(), seed=seed)
        self.rig = rig
        params: RigParams = (rig.params if isinstance(rig, ParametrisedRig) else None) or RigParams.default()
        self.params = params
        self.fs = float(rig.fs)
        self._ts_ns = round(1e9 / self.fs)
        self.deadline_s = params.delay_s if deadline_s is None else float(deadline_s)
        if self.mode is Mode.WALLCLOCK and not 0 < self.deadline_s < 1 / self.fs:
            raise ValueError(f"deadline_s = {self.deadline_s!r} s must be in (0, Ts = {1 / self.fs:g} s) in "
                             f"wallclock mode (default: the rig's command delay d)")
        if not 0 <= self.deadline_s < 1 / self.fs:
            raise ValueError(f"deadline_s = {self.deadline_s!r} s must be in [0, Ts = {1 / self.fs:g} s)")
        self._deadline_ns = round(self.deadline_s * 1e9)
        self.miss_limit = miss_limit
        self.link_timeout_s, self.session_timeout_s = link_timeout_s, session_timeout_s
        self._res = params.sensor.resolution_m
        self._dac_max = params.dac.range_V
        self._has_end_stop = hasattr(type(rig), "fine_at_end_stop")

        family, addr = resolve(host, port)
        check_specific_address(addr[0], "emulator address")
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind(addr)
        except OSError as e:
            self._sock.close()
            raise OSError(e.errno, f"cannot bind the emulator to {host}:{port}: {e.strerror}") from e
        self._sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self.address: tuple[str, int] = self._sock.getsockname()[:2]

        self._limits = FrameLimits.from_rig(params)  # a RESET off the rail is a `value` reject
        self._enc = FrameEncoder(self._limits)
        self._dec = FrameDecoder(accept=(FrameType.COMMAND, FrameType.RESET), limits=self._limits)
        self._rx = bytearray(2048)
        self._rxv = memoryview(self._rx)
        self._stats = EmulatorStats(rejected=self._dec.rejects)
        self._loop: TargetLoop | None = None
        try:
            self.engine = pick_engine(self.mode, engine, rig, self.faults)
            if self.engine == "compiled":
                self._loop = TargetLoop(self._sock, rig, key=self.key, ts_ns=self._ts_ns,
                                        deadline_ns=self._deadline_ns, miss_limit=miss_limit,
                                        session_timeout_s=session_timeout_s, limits=self._limits,
                                        dac_max_V=self._dac_max, resolution_m=self._res, faults=self.faults,
                                        latency_capacity=LATENCY_CAPACITY)
        except BaseException:
            self._sock.close()
            raise
        python_wallclock = self.mode is Mode.WALLCLOCK and self._loop is None
        self._latency = np.zeros(LATENCY_CAPACITY if python_wallclock else 0, dtype=np.int64)
        self._n_latency = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._session: int | None = None
        self._served: dict[int, None] = {}  # the last SESSION_MEMORY session ids, oldest first
        self._peer = None
        self._dec_cmd = None
        self._t0 = 0
        self._t_sent = [0] * _RING  # send time of the last _RING sensor frames, ns
        self._new_session_state()

    def _new_session_state(self) -> None:
        self._tick = 0
        self._armed = False
        self._watchdog = False
        self._u_f = self._u_c = 0.0  # the DAC outputs (held between commands)
        self._missed_run = self._missed_total = self._rejected_total = 0
        self._cmd_missed = False
        self._awaiting = False  # y[tick] sent, its command not yet in
        self._running = False  # wallclock: the clock runs (after the first command)
        self._lock_lost = self._lock_lost_c = False
        self._released = False  # the peer's last frame was a DISARM: another host may take over
        self._stuck: int | None = None
        self._silent = False
        self._amp_fault = False
        self._counts_f = self._counts_c = 0
        self._injector.new_session()
        self._dropped = False
        self._late = False
        self._status = 0
        self._last_heard = perf_counter()
        self._sent_tick = self._lat_tick = -1

    # -- state for tests and operators -----------------------------------------------------
    @property
    def applied(self) -> tuple[float, float]:
        """(u_f, u_c) the target outputs now, V."""
        return self._loop.applied if self._loop is not None else (self._u_f, self._u_c)

    @property
    def armed(self) -> bool:
        return self._loop.armed if self._loop is not None else self._armed

    @property
    def status(self) -> Status:
        """Status bits of the last sensor frame built."""
        return Status(self._loop.status if self._loop is not None else self._status)

    @property
    def tick(self) -> int:
        """The tick of the last sensor frame built."""
        return self._loop.tick if self._loop is not None else self._tick

    @property
    def stats(self) -> EmulatorStats:
        """The target's counters (python engine: live; compiled: a snapshot of both sides' counters)."""
        if self._loop is None:
            return self._stats
        return self._loop.snapshot(self._stats)

    def latencies_s(self) -> np.ndarray:
        """Wallclock: round trip y[n] sent -> its command u[n] received (on time or late), s (the
        target's own measurement)."""
        lat = self._loop.latencies_ns() if self._loop is not None else self._latency[: self._n_latency]
        return lat * 1e-9

    # -- threaded form ---------------------------------------------------------------------
    def start(self) -> Emulator:
        """Serve in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            raise RuntimeError("the emulator is already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve_guarded, name="dsa-mj-emulator", daemon=True)
        self._thread.start()
        return self

    def _serve_guarded(self) -> None:
        try:
            self.serve(self._stop)
        except BaseException as e:  # reported by stop(): a test must see the emulator fail
            self.error = e

    def close(self) -> None:
        """Release the socket (the served rig is the caller's)."""
        self._sock.close()

    def stop(self) -> None:
        """Stop the thread, close the socket; re-raise an error of the serving thread."""
        self._stop.set()
        if self._loop is not None:  # the compiled engine's kernel hears it within its tick
            self._loop.request_stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.close()
        if self.error is not None:
            raise RuntimeError(f"the emulator failed: {self.error!r}") from self.error

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- serving ---------------------------------------------------------------------------
    def serve(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Serve until ``stop`` is set or ``duration_s`` of wall time has passed."""
        stop = stop or self._stop
        t_end = math.inf if duration_s is None else perf_counter() + duration_s
        if self._loop is not None:
            return self._serve_compiled(stop, t_end)
        while not stop.is_set() and perf_counter() < t_end:
            if self._running:
                self._wallclock_tick(stop)
            else:
                self._wait_event()

    def _serve_compiled(self, stop: threading.Event, t_end: float) -> None:
        """The compiled engine: Python waits for a RESET while no session is live; the kernel serves
        each session and returns for an authentic RESET, the host gone, or the stop."""
        loop = self._loop
        try:
            while not stop.is_set() and perf_counter() < t_end:
                if self._session is None:
                    self._wait_event()
                    continue
                event = loop.run(stop, t_end)
                if event == EV_RESET:
                    buf, n, addr = loop.reset_datagram()
                    self._on_datagram(buf, n, addr)
                elif event == EV_HOST_GONE:
                    loop.disarm()
                    self._session = None
                elif event == EV_STOP:
                    break
        finally:
            loop.disarm()  # whatever ends serving leaves the outputs at 0 V

    def _wait_event(self) -> None:
        """Blocking wait (idle, lockstep, or wallclock before its first command). The host's timeout
        is checked after every datagram too: only the live session's valid frames feed it, so that
        traffic from anyone else cannot keep a dead host's outputs applied."""
        if self._poll.poll(_IDLE_POLL_MS):
            self._handle_event()
        if self._loop is None and self._session is not None and perf_counter() - self._last_heard > (
                self.link_timeout_s if self.mode is Mode.LOCKSTEP else self.session_timeout_s):
            self._host_gone()

    def _handle_event(self) -> None:
        r = self._receive()
        if r is None or self._session is None:
            return
        if r is _CMD:
            if self.mode is Mode.WALLCLOCK:  # the clock starts with the first command
                self._t0 = perf_counter_ns() - self._tick * self._ts_ns
                self._running = True
            self._advance(self._dec_cmd)
        elif self.mode is Mode.LOCKSTEP and (r is _LATE or (r is _BAD and self._awaiting)):
            self._advance(None)  # the answer to this tick came late or garbled: a miss
        if self.mode is Mode.LOCKSTEP:  # nobody can answer a lost frame: a miss, at most miss_limit
            for _ in range(self.miss_limit):  # in a row (the watchdog has zeroed the outputs by then)
                if not self._dropped or self._session is None:
                    break
                self._advance(None)

    def _host_gone(self) -> None:
        if self.mode is Mode.LOCKSTEP:
            if self._armed or self._u_f or self._u_c:
                self._disarm()
                self._watchdog = True
                self._stats.link_watchdog += 1
            self._last_heard = perf_counter()
            self._released = True  # another host may take over (this one may still resume)
        else:
            self._disarm()
            self._session = None
            self._running = False

    def _wallclock_tick(self, stop: threading.Event) -> None:
        """One tick: y[n] at t0 + n Ts, wait for u[n] until the deadline, advance."""
        n = self._tick
        t_sched = self._t0 + n * self._ts_ns
        t_send = t_sched + (self._deadline_ns if self._late else 0)
        while perf_counter_ns() < t_send:
            if self._poll.poll(0):
                self._receive()
                if not self._running:
                    return
        now = perf_counter_ns()
        if now - t_send > self._ts_ns:  # a whole tick late: re-anchor the clock
            self._stats.reanchored += 1
            self._t0 += now - t_send
            t_sched += now - t_send
        self._transmit()
        deadline = t_sched + self._deadline_ns
        cmd = None
        while perf_counter_ns() < deadline:
            if self._poll.poll(0):
                r = self._receive()
                if not self._running:
                    return
                if r is _CMD:
                    cmd = self._dec_cmd
                    break
        self._advance(cmd)
        if perf_counter_ns() > self._t0 + self._tick * self._ts_ns:  # the next tick starts late
            self._stats.overruns += 1
        if perf_counter() - self._last_heard > self.session_timeout_s or stop.is_set():
            self._host_gone()

    def _receive(self) -> str | None:
        """Read and handle one datagram. Returns _CMD (the command for this tick is in
        self._dec_cmd), _LATE (it came too late), _BAD (malformed, from the peer), _RESET or None."""
        try:
            n, addr = self._sock.recvfrom_into(self._rx)
        except (BlockingIOError, ConnectionRefusedError):
            return None
        return self._on_datagram(self._rxv, n, addr)

    def _on_datagram(self, rxv: memoryview, n: int, addr) -> str | None:
        """Handle the datagram rxv[:n] from ``addr`` (:meth:`_receive`; the compiled engine hands
        over the authentic RESETs it received)."""
        f = self._dec.try_decode(rxv, n)
        if f is None:
            if addr == self._peer and not self._silent:
                self._rejected_total += 1  # a miss in lockstep, but no sign of a live host
                return _BAD
            return None
        if f.TYPE is FrameType.RESET:
            if not tag_ok(self.key, rxv, n):  # not from a holder of the key: refused
                self._stats.unauthenticated += 1
                return None
            if f.session in self._served:  # answered already: never restart a session for a copy
                self._stats.reset_repeated += 1
                return None
            if addr != self._peer and self._session_live():
                self._stats.reset_refused += 1  # no takeover of another host's session
                return None
            self._start_session(f.session, f.x_c0_m, addr)
            return _RESET
        if self._silent:
            return None
        if addr != self._peer or f.session != self._session:
            self._stats.foreign += 1
            return None
        if self._loop is not None:  # no session live here: the kernel serves the live one
            self._stats.foreign += 1
            return None
        if not tag_ok(self._session_key, rxv, n):  # not the session's host: refused
            self._stats.unauthenticated += 1
            return None
        self._last_heard = perf_counter()
        if self._running and self._lat_tick < f.tick <= self._sent_tick < f.tick + _RING:
            # wallclock: round trip of the frame this command answers, on time or not (once per tick)
            self._lat_tick = f.tick
            k = self._n_latency
            if k < len(self._latency):
                self._latency[k] = perf_counter_ns() - self._t_sent[f.tick % _RING]
                self._n_latency = k + 1
        self._released = bool(f.flags & _DISARM)
        if self._released:  # honoured whatever tick it carries
            self._disarm()
        if f.tick != self._tick or not self._awaiting:
            self._stats.stale += 1
            return None
        self._awaiting = False
        if self._late:
            self._stats.stale += 1
            return _LATE
        self._dec_cmd = f
        return _CMD

    def _session_live(self) -> bool:
        """A session whose peer may still be driving the rig: not released by a DISARM as its last
        frame, and heard from within the link (lockstep) or session (wallclock) timeout."""
        if self._session is not None and self._loop is not None:
            return self._loop.live(self.session_timeout_s)
        if self._session is None or self._released:
            return False
        timeout = self.link_timeout_s if self.mode is Mode.LOCKSTEP else self.session_timeout_s
        return perf_counter() - self._last_heard <= timeout

    def _start_session(self, session: int, x_c0: float, addr) -> None:
        if len(self._served) >= SESSION_MEMORY:
            del self._served[next(iter(self._served))]  # forget the oldest
        self._served[session] = None
        self._session, self._peer = session, addr
        nonce = new_nonce()
        self._session_key = session_key(self.key, session, nonce)
        self._new_session_state()
        if self.vary_trials and hasattr(self.rig, "trial"):  # a lab rig's move-to-move randomness
            self.rig.trial = self._stats.sessions
        self._stats.sessions += 1
        meas = self.rig.reset(x_c0)
        self._send(self._enc.info(session, self.fs, self._res, self.deadline_s, self.miss_limit,
                                  int(self.mode), nonce, key=self.key), addr)
        if self._loop is not None:  # the kernel builds and sends y[0] when it runs
            self._loop.new_session(session, self._session_key, addr)
            return
        self._apply_faults(0)
        self._build(meas)
        self._transmit()

    def _disarm(self) -> None:
        self._armed = False
        self._u_f = self._u_c = 0.0

    def _advance(self, cmd) -> None:
        """Apply u[n] (``cmd``, or a miss), step the rig to n+1, build and send y[n+1]."""
        self._awaiting = False
        if cmd is not None:
            fl = cmd.flags
            if fl & _DISARM:
                self._disarm()
            elif fl & _ARM and not self._amp_fault:
                self._armed = True
                self._watchdog = False
            if fl & _REHOME:
                self.rig.rehome()
                self._lock_lost = self._lock_lost_c = False
            if self._armed:
                r = self._dac_max
                self._u_f = min(max(cmd.u_f, -r), r)
                self._u_c = min(max(cmd.u_c, -r), r)
            self._missed_run = 0
            self._cmd_missed = False
            self._stats.commands += 1
        else:
            self._missed_run += 1
            self._missed_total += 1
            self._cmd_missed = True
            self._stats.missed += 1
            if self._armed and self._missed_run >= self.miss_limit:
                self._disarm()
                self._watchdog = True
        n = self._tick + 1
        self._apply_faults(n)
        if self._amp_fault or not self._armed:
            self._u_f = self._u_c = 0.0
        meas = self.rig.step(self._u_f, self._u_c)
        self._tick = n
        self._stats.ticks += 1
        self._build(meas)
        if self.mode is Mode.LOCKSTEP:
            self._transmit()

    def _apply_faults(self, n: int) -> None:
        """Fault state at tick n (:meth:`hw.faults.FaultInjector.at`)."""
        self._late = self._dropped = False
        if not self.faults:
            return
        now = self._injector.at(n)
        if now.lock_loss:
            self._lock_lost = True
        if now.silent:
            self._silent = True
        self._late = now.late
        if now.amp_fault and not self._amp_fault:
            self._disarm()
        self._amp_fault = now.amp_fault
        if now.stuck_sensor and self._stuck is None:
            self._stuck = self._counts_f
        elif not now.stuck_sensor:
            self._stuck = None

    def _counts(self, x: float) -> int | None:
        """x (m) in counts; None if no count can report it (not finite, or beyond the frames' range):
        the head then loses lock and keeps its last count, until REHOME."""
        try:
            c = round(x / self._res)
        except (ValueError, OverflowError):
            c = None
        if c is None or not self._limits.counts_in_range(c):
            self._stats.out_of_range += 1
            return None
        return c

    def _build(self, meas: Measurement) -> None:
        """Encode y[tick] from the rig's measurement and the target's state."""
        lock_f = meas.lock_f and not self._lock_lost
        if lock_f:
            c = self._counts(meas.x_f)
            if c is None:
                lock_f, self._lock_lost = False, True
            else:
                self._counts_f = c
        lock_c = meas.lock_c and not self._lock_lost_c
        if lock_c:
            c = self._counts(meas.x_c)
            if c is None:
                lock_c, self._lock_lost_c = False, True
            else:
                self._counts_c = c
        st = (_LOCK_F if lock_f else 0) | (_LOCK_C if lock_c else 0)
        st |= _ARMED if self._armed else _ZEROED
        if self._has_end_stop and self.rig.fine_at_end_stop:
            st |= _STROKE_SWITCH
        if self._amp_fault:
            st |= _AMP_FAULT
        if self._cmd_missed:
            st |= _CMD_MISSED
        if self._watchdog:
            st |= _WATCHDOG
        self._status = st
        self._frame = self._enc.sensor(self._session, self._tick,
                                       self._counts_f if self._stuck is None else self._stuck,
                                       self._counts_c, self._u_f, self._u_c, st, self._missed_run,
                                       self._missed_total, self._rejected_total)

    def _transmit(self) -> None:
        """Send y[tick] as the injected faults allow; from now on its command is awaited."""
        self._awaiting = True
        if self._silent:
            return
        self._sent_tick = self._tick
        self._t_sent[self._tick % _RING] = perf_counter_ns()
        buf, peer, n = self._frame, self._peer, self._tick
        if self.faults:
            datagrams = self._injector.wire(n, buf)
            if not datagrams:
                self._dropped = True
            for d in datagrams:
                self._send(d, peer)
            return
        self._send(buf, peer)

    def _send(self, buf, peer) -> None:
        try:
            self._sock.sendto(buf, peer)
        except OSError:  # the host went away; its silence is handled by the timeouts
            pass
