"""The emulator's compiled wallclock engine (hw/target_loop.py) on loopback: the frames it sends against
an independent LinearRig, the watchdog, DISARM, sessions and tags, strangers' frames, faults, and a
real host (UdpRig). No assertion on timing: the host here is silent on purpose, or slow (a loaded
machine), and every check holds however late it is."""

import random
import socket
import time

import numpy as np
import pytest
from cli_process import wait_until

from dsa_mj.params import RigParams
from dsa_mj.sim.linear_rig import LinearRig
from hw.auth import new_key, session_key
from hw.driver import UdpRig
from hw.emulator import Emulator
from hw.faults import Fault, FaultKind
from hw.protocol import CommandFlag, FrameDecoder, FrameEncoder, FrameLimits, FrameType, Mode, Status

RIG = RigParams.default()
HOST = "127.0.0.1"
ARM, DISARM = int(CommandFlag.ARM), int(CommandFlag.DISARM)


class RawHost:
    """A host speaking the frames by hand (hw.protocol's codec), to see every frame the target sends."""

    def __init__(self, em: Emulator, key: bytes | None = None):
        self.em, self.key = em, em.key if key is None else key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.sock.settimeout(2.0)
        self.enc = FrameEncoder()
        self.dec = FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), reuse=False)
        self.session = self.session_key = None

    def reset(self, session: int):
        self.sock.sendto(self.enc.reset(session, 0.0, key=self.key), self.em.address)
        info = self.dec.decode(self.sock.recv(200))
        while info.TYPE is not FrameType.INFO:  # an earlier session's frames, queued
            info = self.dec.decode(self.sock.recv(200))
        assert info.session == session
        self.session, self.session_key = session, session_key(self.key, session, info.nonce)
        y0 = self.sensor()
        assert y0.session == session
        return info, y0

    def command(self, tick: int, u_f: float, u_c: float, flags: int = 0, key: bytes | None = None) -> bytes:
        buf = bytes(self.enc.command(self.session, tick, u_f, u_c, flags, key=key or self.session_key))
        self.sock.sendto(buf, self.em.address)
        return buf

    def sensor(self):
        f = self.dec.decode(self.sock.recv(200))
        assert f.TYPE is FrameType.SENSOR
        return f

    def close(self) -> None:
        self.sock.close()


def _compiled(**kw) -> Emulator:
    kw.setdefault("mode", "wallclock")
    em = Emulator(LinearRig(RIG, noise=False), engine="compiled", **kw)
    assert em.engine == "compiled"
    return em.start()


def _counts(x: float) -> int:
    return round(x / RIG.sensor.resolution_m)


def test_frames_follow_the_plant_and_the_watchdog_zeroes_after_miss_limit_misses():
    """Armed at tick 0, then silent: y[1] carries u[0]; each tick after is a miss (u[0] held) until
    the miss_limit-th, which zeroes and disarms. Every count is an independent LinearRig's."""
    limit = 5
    em = _compiled(miss_limit=limit)
    host = RawHost(em)
    try:
        info, y0 = host.reset(11)
        assert (info.mode, info.deadline_s, info.miss_limit) == (Mode.WALLCLOCK, RIG.delay_s, limit)
        assert (y0.tick, y0.session, y0.u_f) == (0, 11, 0.0) and y0.status & Status.OUTPUTS_ZEROED
        u = (0.5, 0.25)
        host.command(0, *u, ARM)
        frames = [host.sensor() for _ in range(12)]
    finally:
        em.stop()
        host.close()
    assert [f.tick for f in frames] == list(range(1, 13))
    direct = LinearRig(RIG, noise=False)
    direct.reset()
    for k, f in enumerate(frames):  # frames[k] is y[k+1]: k misses before it
        held = k < limit
        applied = u if held else (0.0, 0.0)
        m = direct.step(*applied)
        assert (f.u_f, f.u_c) == applied and f.missed_run == k and f.missed_total == k, f
        assert bool(f.status & Status.ARMED) == held and bool(f.status & Status.WATCHDOG) == (not held)
        assert bool(f.status & Status.CMD_MISSED) == (k > 0)
        assert (f.counts_f, f.counts_c) == (_counts(m.x_f), _counts(m.x_c)), k
    assert frames[-1].counts_f != 0  # the plant moved


def test_disarm_is_honoured_whatever_tick_it_carries():
    em = _compiled(miss_limit=10**6)
    host = RawHost(em)
    try:
        host.reset(5)
        host.command(0, 1.0, 0.5, ARM)
        assert host.sensor().u_f == 1.0
        assert em.armed
        host.command(0, 3.0, 3.0, DISARM)  # stale tick 0: not applied, but the outputs drop
        assert wait_until(lambda: not em.armed and em.applied == (0.0, 0.0))
        assert em.stats.stale >= 1
        f = host.sensor()
        while f.status & Status.ARMED:
            f = host.sensor()
        assert f.u_f == 0.0 and f.status & Status.OUTPUTS_ZEROED
    finally:
        em.stop()
        host.close()


def test_strangers_and_bad_frames_are_counted_and_never_hold_off_the_host_timeout():
    """The host arms, then sends only frames that do not count (garbage, a wrong tag); a stranger
    replays its valid command and sends garbage. No watchdog by misses (a huge miss limit): only
    the host timeout can end the session, and it does."""
    em = _compiled(miss_limit=10**6, session_timeout_s=0.3)
    host, stranger = RawHost(em), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind((HOST, 0))
    rnd = random.Random(0)
    try:
        host.reset(21)
        valid = host.command(0, 0.2, 0.0, ARM)
        assert host.sensor().status & Status.ARMED
        t_end = time.perf_counter() + 0.6
        n = 0
        while time.perf_counter() < t_end and em.armed:
            stranger.sendto(valid, em.address)  # a replay from elsewhere: foreign
            stranger.sendto(bytes(rnd.randrange(256) for _ in range(rnd.randrange(80))), em.address)
            host.command(em.tick, 0.2, 0.0, key=new_key())  # the host's address, not its key
            host.sock.sendto(b"DSAF" + bytes(50), em.address)  # the host's address, garbage
            n += 1
            time.sleep(2e-3)
        assert wait_until(lambda: not em.armed and em.applied == (0.0, 0.0), 2.0)
        st = em.stats
        assert st.foreign >= 1 and st.unauthenticated >= 1 and sum(st.rejected.values()) >= n
        ticks = em.stats.ticks
        time.sleep(0.05)
        assert em.stats.ticks == ticks  # the session ended: the clock stopped
    finally:
        em.stop()
        host.close()
        stranger.close()


def test_sessions_need_the_key_and_follow_the_session_rules():
    em = _compiled(miss_limit=10**6)
    host, intruder = RawHost(em, key=new_key()), RawHost(em)
    try:
        host.sock.settimeout(0.3)
        host.sock.sendto(host.enc.reset(1, 0.0, key=host.key), em.address)
        with pytest.raises(TimeoutError):
            host.sock.recv(200)  # a RESET tagged with another key gets no answer
        assert wait_until(lambda: em.stats.unauthenticated == 1)
        host.key = em.key
        host.sock.settimeout(2.0)
        host.reset(2)
        host.command(0, 0.1, 0.0, ARM)
        host.sensor()
        intruder.sock.sendto(intruder.enc.reset(3, 0.0, key=em.key), em.address)  # a live session: refused
        assert wait_until(lambda: em.stats.reset_refused == 1)
        assert em.armed
        host.sock.sendto(host.enc.reset(2, 0.0, key=em.key), em.address)  # a copy of a served RESET
        assert wait_until(lambda: em.stats.reset_repeated == 1)
        _, y0 = host.reset(4)  # the same host, a new session: tick 0, disarmed, a fresh nonce
        assert (y0.session, y0.tick) == (4, 0) and not y0.status & Status.ARMED and not em.armed
        host.command(0, 0.3, 0.0, ARM)
        f = host.sensor()
        while f.session != 4 or f.tick != 1:
            f = host.sensor()
        assert f.u_f == 0.3 and em.stats.sessions == 2
    finally:
        em.stop()
        host.close()
        intruder.close()


def test_compiled_faults_drop_and_amplifier_fault():
    em = _compiled(miss_limit=10**6, faults=[Fault(FaultKind.DROP, 4), Fault(FaultKind.AMP_FAULT, 7, 0)])
    host = RawHost(em)
    try:
        host.reset(9)
        host.command(0, 0.4, 0.0, ARM)
        frames = [host.sensor() for _ in range(10)]
    finally:
        em.stop()
        host.close()
    ticks = [f.tick for f in frames]
    assert ticks == [1, 2, 3, 5, 6, 7, 8, 9, 10, 11]  # y[4] dropped
    for f in frames:
        faulted = f.tick >= 7
        assert bool(f.status & Status.AMP_FAULT) == faulted
        assert (f.u_f == 0.0) == faulted and bool(f.status & Status.ARMED) == (not faulted)


def test_what_the_compiled_engine_cannot_serve_is_refused_in_one_line_and_auto_falls_back():
    class Other(LinearRig):
        pass

    for rig, faults, match in ((Other(RIG), (), "LinearRig"),
                               (LinearRig(RIG), (Fault(FaultKind.CORRUPT, 3),), "corrupt")):
        with pytest.raises(ValueError, match=match) as e:
            Emulator(rig, mode="wallclock", faults=faults, engine="compiled")
        assert "\n" not in str(e.value) and "python engine" in str(e.value)
        em = Emulator(rig, mode="wallclock", faults=faults)
        assert em.engine == "python"
        em.close()
    with pytest.raises(ValueError, match="wallclock"):
        Emulator(LinearRig(RIG), mode="lockstep", engine="compiled")


def test_the_compiled_target_serves_a_udp_host():
    """UdpRig (non-strict: a slow host skips ticks) drives ~0.2 s: every tick is a command applied or
    a miss, the host decodes every frame, the target timed its answers."""
    em = _compiled()
    host = UdpRig(*em.address, key=em.key, allow_arm=True, strict=False, timeout_s=2.0)
    try:
        host.reset()
        assert host.mode is Mode.WALLCLOCK
        host.arm()
        for n in range(4000):
            host.step(0.05 * np.sin(n / 50), 0.0)
        assert host.tick >= 4000 and host.stats.bad_frames == 0 and host.stats.target_rejected == 0
        host.close()  # DISARM
        assert wait_until(lambda: not em.armed and em.applied == (0.0, 0.0))
        em.stop()  # the counters final (read while it serves, a tick may be half counted)
        st = em.stats
        assert st.sessions == 1 and st.commands >= 1 and st.commands + st.missed == st.ticks >= 4000
        lat = em.latencies_s()
        assert 1 <= len(lat) <= st.ticks and np.all(lat > 0)
    finally:
        em.stop()


def _at_tick_5(ts_ns: int, dl_ns: int, arrange):
    """A compiled target at tick 5 of a session, y[5] sent, whose thread looks at the socket only after
    what ``arrange(send_command, st, t_sent)`` set up (its clock, the host's command for tick 5
    queued); served until the silent host is gone (50 ms). (The target's stats, y[6] as the host got
    it: what was applied over tick 5.)"""
    from hw.target_kernel import RING, TargetState, serve_session
    from hw.target_loop import TargetLoop

    key, skey = new_key(), new_key()
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind((HOST, 0))
    target.setblocking(False)
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind((HOST, 0))
    host.settimeout(2.0)
    command = bytes(FrameEncoder().command(7, 5, 0.5, 0.25, ARM, key=skey))
    try:
        loop = TargetLoop(target, LinearRig(RIG, noise=False), key=key, ts_ns=ts_ns, deadline_ns=dl_ns,
                          miss_limit=1000, session_timeout_s=0.05, limits=FrameLimits.from_rig(RIG),
                          dac_max_V=RIG.dac.range_V, resolution_m=RIG.sensor.resolution_m)
        loop.new_session(7, skey, host.getsockname())
        st = loop.st
        st[TargetState.SEND_NOW] = 0
        st[TargetState.RUNNING] = st[TargetState.AWAITING] = 1
        st[TargetState.PHASE] = 1  # y[n] sent, waiting for u[n]
        st[TargetState.TICK] = st[TargetState.SENT_TICK] = 5
        loop.t_sent[5 % RING] = -(1 << 62)  # y[5] left on time unless arranged otherwise
        arrange(lambda: host.sendto(command, target.getsockname()), st, loop.t_sent)
        st[TargetState.LAST_HEARD] = time.monotonic_ns()
        serve_session(*loop.kernel_args())  # returns when the silent host is gone
        y6 = FrameDecoder(accept=(FrameType.SENSOR,), reuse=False).decode(host.recv(200))
        return loop.stats, y6
    finally:
        target.close()
        host.close()


def _stalled_target(command_first: bool):
    """The deadline of u[5] passed before the target's thread looks (a stall, set by its clock); the
    host's command was sent 2 ms before that deadline (``command_first``) or 2 ms after it."""
    from hw.target_kernel import TargetState

    ts_ns, dl_ns = round(1e9 / RIG.fs_hz), round(RIG.delay_s * 1e9)

    def arrange(send, st, t_sent):
        if command_first:
            send()
            time.sleep(0.002)
        deadline = time.monotonic_ns()
        if not command_first:
            time.sleep(0.002)
            send()
        st[TargetState.T0] = deadline - 5 * ts_ns - dl_ns  # t_5 + d: the moment chosen above

    return _at_tick_5(ts_ns, dl_ns, arrange)


def test_a_command_is_judged_by_when_it_arrived_not_by_when_a_stalled_target_read_it():
    """The socket stamps each datagram's arrival: a command that came before the deadline is applied
    though the target's thread read it after (counted late_read), as a rig's hardware would; one
    that came after the deadline is a miss. y[6] reports what was applied over tick 5."""
    from hw.target_kernel import TargetStats

    stats, y6 = _stalled_target(command_first=True)
    assert (y6.tick, y6.u_f, y6.u_c) == (6, 0.5, 0.25) and y6.status & Status.ARMED
    assert stats[TargetStats.LATE_READ] == 1 and stats[TargetStats.COMMANDS] == 1
    stats, y6 = _stalled_target(command_first=False)
    assert (y6.tick, y6.u_f, y6.u_c) == (6, 0.0, 0.0) and not y6.status & Status.ARMED
    assert stats[TargetStats.LATE_READ] == 0 and stats[TargetStats.COMMANDS] == 0
    assert stats[TargetStats.MISSED] >= 1 and stats[TargetStats.STALE] == 1


def test_a_sensor_frame_the_target_sent_late_leaves_the_host_its_whole_deadline():
    """A slow rig (Ts 10 ms, d 4 ms) whose y[5] left 3 ms after it was due (the target's own stall):
    the host's answer, 1 ms after y[5] left, is past t_5 + d but within d of y[5]'s departure: on
    time (a rig's hardware sends on time; the target's lateness is not the host's)."""
    from hw.target_kernel import TargetState, TargetStats

    ts_ns, dl_ns = 10_000_000, 4_000_000

    def arrange(send, st, t_sent):
        base = time.monotonic_ns()
        send()  # arrives at ~base
        st[TargetState.T0] = base - 6_000_000 - 5 * ts_ns  # t_5 = base - 6 ms: t_5 + d = base - 2 ms
        t_sent[5] = base - 3_000_000  # y[5] left at base - 3 ms: its deadline base + 1 ms

    stats, y6 = _at_tick_5(ts_ns, dl_ns, arrange)
    assert (y6.tick, y6.u_f, y6.u_c) == (6, 0.5, 0.25) and y6.status & Status.ARMED
    assert stats[TargetStats.COMMANDS] >= 1 and stats[TargetStats.STALE] == 0
