"""Emulator + UdpRig on loopback: lock-step traces, fault injection through the supervisor,
the target's miss watchdog, arming, binding and configuration checks, wall-clock pacing."""

import math
import random
import socket
from dataclasses import astuple
from time import perf_counter

import pytest
from cli_process import wait_until

from dsa_mj.design.params import NominalModel
from dsa_mj.params import ConfigError, RigParams
from dsa_mj.sim.linear_rig import LinearRig
from hw.auth import new_key, session_key
from hw.driver import UdpRig
from hw.emulator import Emulator
from hw.faults import Fault, FaultKind
from hw.protocol import DEFAULT_MISS_LIMIT, CommandFlag, FrameDecoder, FrameEncoder, FrameType, Mode, Status
from hw.safety import RigFault, SafetyLimits, SupervisedRig, TripError, TripReason

RIG = RigParams.default()
LIM = SafetyLimits.from_rig(RIG)
HOST = "127.0.0.1"
TS = RIG.ts_s



def _host(em: Emulator, **kw) -> UdpRig:
    kw.setdefault("allow_arm", True)
    kw.setdefault("timeout_s", 2.0)
    return UdpRig(*em.address, key=em.key, **kw)


# -- the light rig against closed forms ---------------------------------------------------------
def test_linear_rig_is_the_exact_zoh_of_two_free_masses():
    """k = c = 0: constant forces from tick 0 give x = F (t - d)^2 / (2 m) exactly at the ticks (ZOH
    with the command delay d is exact for a double integrator); the fine's coil reacts on the
    carriage, (3)."""
    rig = RIG.updated({"fine": {"k_N_per_m": 0.0, "c_N_s_per_m": 0.0}})
    p = NominalModel.from_rig(rig)
    lr = LinearRig(rig, noise=False)
    u_f, u_c = 0.02, 0.1
    for _ in range(200):
        lr.step(u_f, u_c)
    t = 200 * rig.ts_s - rig.delay_s
    assert lr.truth.x_f == pytest.approx(p.K_af * u_f * t**2 / (2 * p.m_f), rel=1e-9)
    assert lr.truth.x_c == pytest.approx((p.K_ac * u_c - p.K_af * u_f) * t**2 / (2 * p.m_c), rel=1e-9)


def test_linear_rig_settles_to_the_static_deflection_and_keeps_its_centre_of_mass():
    p = NominalModel.from_rig(RIG)
    lr = LinearRig(RIG, noise=False)
    u_f = 0.5
    n = int(0.6 / RIG.ts_s)  # 15 time constants 2 m_f / c
    for _ in range(n):
        lr.step(u_f, 0.0)
    tr = lr.truth
    assert tr.x_f - tr.x_c == pytest.approx(p.K_af * u_f / p.k, rel=1e-5)  # k d = K_af u_f, (2)
    # no external force: the centre of mass stays put, up to rounding integrated twice (n^2 eps)
    assert abs(p.m_f * tr.x_f + p.m_c * tr.x_c) < 10 * n**2 * 2.2e-16 * p.m_f * abs(tr.x_f)


def test_linear_rig_sensors_quantise_and_lose_lock_above_v_max():
    lr = LinearRig(RIG, seed=4)
    m = lr.step(0.3, 0.0)
    assert m.x_f == round(m.x_f / RIG.sensor.resolution_m) * RIG.sensor.resolution_m  # a whole count
    v_max = RIG.sensor.v_max_m_per_s
    for _ in range(100):  # 10 V: 370 m/s^2 on the mover, past 0.4 m/s in ~1 ms (20 ticks)
        v_before = lr.truth.v_f
        m = lr.step(10.0, 0.0)
        if not m.lock_f:
            break
    assert not m.lock_f and m.lock_c
    assert abs(v_before) <= v_max < abs(lr.truth.v_f)  # lost exactly when the speed passed v_max
    x_lost = m.x_f
    m = lr.step(10.0, 0.0)
    assert not m.lock_f and m.x_f == x_lost  # stays lost, keeps its count
    lr.rehome()
    assert not m.lock_f  # cannot re-lock while still too fast
    for _ in range(400):  # on the end stop the mover moves with the (slow) carriage
        lr.step(10.0, 0.0)
    lr.rehome()
    assert m.lock_f and abs(m.x_f - lr.truth.x_f) < 2 * RIG.sensor.resolution_m


# -- lock-step: the same trace as calling the rig directly --------------------------------------
def _closed_loop_traces(direct, served, ticks: int):
    """Drive ``direct`` and the emulated ``served`` with the same feedback law; return traces."""
    traces = []
    with Emulator(served) as em:
        host = _host(em)
        for rig in (direct, host):
            m = rig.reset(1e-3)
            if rig is host:
                rig.arm()
            rows = []
            for n in range(ticks):
                r = 2e-5 * math.sin(2 * math.pi * 300 * n * TS)
                u_f = 2e3 * (r - (m.x_f - 1e-3)) + 0.1 * math.sin(n / 7)  # feedback: commands follow y
                u_c = 40.0 * (m.x_f - m.x_c)
                m = rig.step(u_f, u_c)
                rows.append((m.tick, m.x_f, m.x_c, m.lock_f, m.lock_c, u_f, u_c))
                if rig is host:
                    assert host.applied == (u_f, u_c)  # the command crossed the link bit-exactly
            traces.append(rows)
        truth = astuple(served.truth) if hasattr(served, "truth") else None  # before close() disarms
        host.close()
    return (*traces, truth)


def test_lockstep_trace_equals_direct_calls_linear_rig():
    direct = LinearRig(RIG, seed=11)
    a, b, truth = _closed_loop_traces(direct, LinearRig(RIG, seed=11), ticks=300)
    assert a == b
    assert astuple(direct.truth) == truth
    assert len({row[1] for row in a}) > 100  # the trace really moves (not all zeros)


def test_lockstep_trace_equals_direct_calls_mujoco_plant():
    plant = pytest.importorskip("dsa_mj.sim.plant")
    direct, served = plant.Plant(RIG, seed=5), plant.Plant(RIG, seed=5)
    a, b, truth = _closed_loop_traces(direct, served, ticks=150)
    assert a == b
    assert astuple(direct.truth) == truth


# -- every injected fault trips the supervisor with its reason and leaves 0 V --------------------
FAULT_TICK = 10


def _constant(n):
    return 0.2, 0.05


def _ramp(n):  # swings u_f: a stuck x_f must show
    return 0.02 * n, 0.0


@pytest.mark.parametrize(("fault", "reason", "command", "trip_tick"), [
    (Fault(FaultKind.DROP, FAULT_TICK), TripReason.SEQUENCE, _constant, FAULT_TICK + 1),
    (Fault(FaultKind.DROP, FAULT_TICK, 0), TripReason.LINK_LOST, _constant, FAULT_TICK - 1),
    (Fault(FaultKind.DUPLICATE, FAULT_TICK), TripReason.SEQUENCE, _constant, None),
    (Fault(FaultKind.REORDER, FAULT_TICK), TripReason.SEQUENCE, _constant, None),
    (Fault(FaultKind.CORRUPT, FAULT_TICK), TripReason.BAD_FRAME, _constant, FAULT_TICK - 1),
    (Fault(FaultKind.LATE, FAULT_TICK, 10), TripReason.DEADLINE, _constant,
     FAULT_TICK + LIM.max_missed_run + 1),
    (Fault(FaultKind.LOCK_LOSS, FAULT_TICK), TripReason.LOCK_LOST, _constant, FAULT_TICK),
    # the count freezes at y[FAULT_TICK - 1]'s value: the unchanged run starts there
    (Fault(FaultKind.STUCK_SENSOR, FAULT_TICK, 0), TripReason.STUCK_SENSOR, _ramp,
     FAULT_TICK - 1 + LIM.stuck_ticks + 1),
    (Fault(FaultKind.SILENT, FAULT_TICK), TripReason.LINK_LOST, _constant, FAULT_TICK - 1),
    (Fault(FaultKind.AMP_FAULT, FAULT_TICK, 0), TripReason.TARGET_FAULT, _constant, FAULT_TICK),
])
def test_injected_fault_trips_with_its_reason_and_zeroes_the_output(fault, reason, command, trip_tick):
    with Emulator(LinearRig(RIG, seed=2), faults=[fault], link_timeout_s=0.1) as em:
        host = _host(em, timeout_s=0.3)
        srig = SupervisedRig(host)
        srig.reset()
        srig.arm()
        with pytest.raises(TripError) as e:
            for n in range(FAULT_TICK + 3 * LIM.stuck_ticks):
                srig.step(*command(n))
        trip = e.value.trip
        assert trip.reason is reason, str(trip)
        if trip_tick is not None:
            assert trip.tick == trip_tick, str(trip)
        assert wait_until(lambda: em.applied == (0.0, 0.0) and not em.armed), em.applied
        host.close()


@pytest.mark.parametrize("command", [_constant, _ramp])
def test_the_same_runs_without_a_fault_do_not_trip(command):
    with Emulator(LinearRig(RIG, seed=2)) as em:
        srig = SupervisedRig(_host(em))
        srig.reset()
        srig.arm()
        for n in range(FAULT_TICK + 3 * LIM.stuck_ticks):
            srig.step(*command(n))
        assert not srig.supervisor.tripped and em.armed
        assert em.applied == command(srig.tick - 1)
        srig.close()


# -- the target's own rules ---------------------------------------------------------------------
def test_missed_commands_hold_the_previous_output_then_the_watchdog_zeroes_it():
    """LATE over ticks [5, 30): the command for each of them misses. The target holds u[4]; the
    20th consecutive miss (tick 24) zeroes the outputs and disarms; only ARM re-arms."""
    start, n_late = 5, 25
    with Emulator(LinearRig(RIG), faults=[Fault(FaultKind.LATE, start, n_late)]) as em:
        host = _host(em)
        host.reset()
        host.arm()

        def u(n):
            return 0.01 * (n + 1), 0.0

        applied = {}
        for n in range(40):
            host.step(*u(n))
            applied[n] = host.applied  # over [n, n+1)
            if n == start + DEFAULT_MISS_LIMIT - 2:
                assert host.target_armed and host.missed_run == DEFAULT_MISS_LIMIT - 1
        for n in range(start):
            assert applied[n] == u(n)
        for n in range(start, start + DEFAULT_MISS_LIMIT - 1):
            assert applied[n] == u(start - 1)  # held
        for n in range(start + DEFAULT_MISS_LIMIT - 1, 40):
            assert applied[n] == (0.0, 0.0)  # watchdog: zero, also once commands are on time again
        assert host.status & Status.WATCHDOG and host.status & Status.OUTPUTS_ZEROED
        assert not host.target_armed and host.missed_total == n_late and host.missed_run == 0
        host.arm()
        host.step(*u(40))
        assert host.applied == u(40) and host.target_armed
        assert not host.status & Status.WATCHDOG
        host.close()


def test_nothing_moves_without_arming_over_the_link():
    served = LinearRig(RIG, noise=False)
    with Emulator(served) as em:
        host = _host(em, allow_arm=False)
        host.reset()
        with pytest.raises(PermissionError, match="--arm"):
            host.arm()
        for _ in range(50):
            m = host.step(5.0, 2.0)
        assert host.applied == (0.0, 0.0) and host.status & Status.OUTPUTS_ZEROED
        assert (m.x_f, m.x_c, served.truth.x_f, served.truth.x_c) == (0.0, 0.0, 0.0, 0.0)
        host.close()


def test_rehome_restores_lock_after_a_lock_loss():
    with Emulator(LinearRig(RIG), faults=[Fault(FaultKind.LOCK_LOSS, 3)]) as em:
        host = _host(em)
        host.reset()
        for _ in range(5):
            m = host.step(0.0, 0.0)
        assert not m.lock_f and m.lock_c
        m = host.step(0.0, 0.0)
        assert not m.lock_f  # stays lost
        host.rehome()
        m = host.step(0.0, 0.0)
        assert m.lock_f and m.lock_c
        host.close()


def test_garbage_from_anyone_is_counted_and_never_stops_the_target():
    rnd = random.Random(0)
    with Emulator(LinearRig(RIG)) as em:
        host = _host(em)
        host.reset()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind((HOST, 0))
        for _ in range(50):
            stranger.sendto(bytes(rnd.randrange(256) for _ in range(rnd.randrange(80))), em.address)
        enc = FrameEncoder()  # a well-formed command from a stranger: ignored
        stranger.sendto(enc.command(12345, host.tick, 9.0, 9.0, 1, key=new_key()), em.address)
        assert wait_until(lambda: em.stats.foreign == 1)
        for _ in range(10):
            host.step(0.0, 0.0)
        assert host.tick == 10 and sum(em.stats.rejected.values()) == 50
        assert host.stats.target_rejected == 0  # garbage not from the peer is not its fault
        stranger.close()
        host.close()


def test_target_counts_malformed_commands_from_its_peer_and_misses_the_tick():
    with Emulator(LinearRig(RIG)) as em:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((HOST, 0))
        sock.settimeout(2.0)
        enc, dec = FrameEncoder(), FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), reuse=False)
        sock.sendto(enc.reset(77, 0.0, key=em.key), em.address)
        info, y0 = dec.decode(sock.recv(100)), dec.decode(sock.recv(100))
        assert info.TYPE is FrameType.INFO and info.mode == Mode.LOCKSTEP and y0.tick == 0
        bad = bytearray(enc.command(77, 0, 0.0, 0.0, key=session_key(em.key, 77, info.nonce)))
        bad[-1] ^= 0xFF
        sock.sendto(bad, em.address)
        y1 = dec.decode(sock.recv(100))
        assert (y1.tick, y1.rejected_total, y1.missed_run) == (1, 1, 1)
        assert y1.status & Status.CMD_MISSED
        sock.close()


def test_disarm_is_honoured_whatever_tick_it_carries():
    with Emulator(LinearRig(RIG), link_timeout_s=60.0) as em:  # not the link watchdog's doing
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((HOST, 0))
        sock.settimeout(2.0)
        enc, dec = FrameEncoder(), FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), reuse=False)
        sock.sendto(enc.reset(5, 0.0, key=em.key), em.address)
        key = session_key(em.key, 5, dec.decode(sock.recv(100)).nonce)
        sock.recv(100)  # y[0]
        sock.sendto(enc.command(5, 0, 1.0, 0.5, int(CommandFlag.ARM), key=key), em.address)
        sock.recv(100)  # y[1]
        assert em.armed and em.applied == (1.0, 0.5)
        sock.sendto(enc.command(5, 0, 3.0, 3.0, int(CommandFlag.DISARM), key=key), em.address)  # stale tick 0
        assert wait_until(lambda: em.applied == (0.0, 0.0) and not em.armed)
        assert em.tick == 1 and em.stats.stale == 1  # not applied as a command, time did not move
        sock.close()


# -- binding, configuration, unreachable targets --------------------------------------------------
def test_wildcard_addresses_are_refused():
    with pytest.raises(ValueError, match="wildcard"):
        Emulator(LinearRig(RIG), host="0.0.0.0")
    with Emulator(LinearRig(RIG)) as em:
        with pytest.raises(ValueError, match="wildcard"):
            UdpRig(*em.address, key=em.key, local_host="0.0.0.0")
        with pytest.raises(ValueError, match="wildcard"):
            UdpRig("0.0.0.0", em.address[1], key=em.key)
        host = _host(em)
        assert host.local_address[0] == HOST and host.address == em.address
        host.close()


def test_a_target_with_another_sample_rate_is_refused():
    other = RIG.updated({"fs_hz": 10000.0})
    with Emulator(LinearRig(other)) as em:
        host = _host(em)
        with pytest.raises(ConfigError, match="10000 Hz"):
            host.reset()
        host.close()


def test_no_target_is_a_lost_link_with_a_clear_message():
    deaf = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    deaf.bind((HOST, 0))  # receives, never answers
    host = UdpRig(*deaf.getsockname(), key=new_key(), reset_timeout_s=0.15)
    t0 = perf_counter()
    with pytest.raises(RigFault) as e:
        host.reset()
    assert e.value.reason is TripReason.LINK_LOST and "no answer to RESET" in str(e.value)
    assert perf_counter() - t0 < 1.0
    host.close()
    port = deaf.getsockname()[1]
    deaf.close()  # now nothing listens: the kernel refuses
    host = UdpRig(HOST, port, key=new_key(), reset_timeout_s=0.15)
    with pytest.raises(RigFault, match="refused"):
        host.reset()
    host.close()
    with pytest.raises(RuntimeError, match="before reset"):
        UdpRig(HOST, port, key=new_key()).step(0.0, 0.0)


def test_step_refuses_a_non_finite_command():
    with Emulator(LinearRig(RIG)) as em:
        host = _host(em)
        host.reset()
        with pytest.raises(ValueError, match="u_f"):
            host.step(math.nan, 0.0)
        host.close()


# -- wall-clock mode ------------------------------------------------------------------------------
@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_wallclock_paces_the_ticks_and_zeroes_the_outputs_of_a_silent_host(engine):
    with Emulator(LinearRig(RIG, noise=False), mode="wallclock", engine=engine) as em:
        assert em.engine == engine
        host = _host(em, strict=False)
        host.reset()
        assert host.mode is Mode.WALLCLOCK
        host.arm()
        t0 = perf_counter()
        for _ in range(200):
            host.step(0.1, 0.0)
        elapsed = perf_counter() - t0
        assert host.tick >= 200
        assert elapsed >= (host.tick - 1) * TS  # y[n] cannot arrive before n Ts of real time
        # the host stops answering: the target zeroes its outputs within miss_limit ticks
        assert wait_until(lambda: bool(em.status & Status.WATCHDOG) or not em.armed)
        assert em.applied == (0.0, 0.0) and not em.armed
        host.close()
