"""The target side never dies on a datagram: range-checked RESETs, positions no
count can carry, a second host's RESET mid-session, and a live-socket fuzz with valid-CRC frames
of extreme field values against a lock-step emulator. Each test says what happened before."""

from __future__ import annotations

import itertools
import math
import socket
import struct
import zlib
from time import perf_counter, sleep

import pytest
from cli_process import wait_until
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement
from hw.auth import TAG_SIZE, session_key, tag
from hw.driver import UdpRig
from hw.emulator import Emulator, LinearRig
from hw.protocol import (
    MAGIC,
    TAGGED,
    VERSION,
    CommandFlag,
    FrameDecoder,
    FrameEncoder,
    FrameType,
    Reject,
    Status,
)
from hw.safety import RigFault, SupervisedRig, TripError, TripReason

RIG = RigParams.default()
HOST = "127.0.0.1"
HOST_FRAMES = (FrameType.SENSOR, FrameType.INFO)



def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    s.settimeout(2.0)
    return s


def _start(sock: socket.socket, em: Emulator, session: int, x_c0: float = 0.0) -> bytes:
    """RESET from ``sock``; assert INFO and y[0] of that session come back; the session's key."""
    sock.sendto(FrameEncoder().reset(session, x_c0, key=em.key), em.address)
    dec = FrameDecoder(accept=HOST_FRAMES, reuse=False)
    got = []
    t_end = perf_counter() + 2.0
    while len(got) < 2:
        assert perf_counter() < t_end, f"no answer to a valid RESET (emulator error: {em.error!r})"
        f = dec.try_decode(sock.recv(200))
        if f is not None and f.session == session:
            got.append(f)
    assert got[0].TYPE is FrameType.INFO and got[1].TYPE is FrameType.SENSOR and got[1].tick == 0
    return session_key(em.key, session, got[0].nonce)


# -- a RESET with a huge finite x_c0 ------------------------------------------------------------------
def test_a_reset_far_off_the_rail_is_rejected_and_the_target_lives():
    """Before: RESET(x_c0 = 1e11 m) reset the rig there; the SENSOR frame's counts (8e19) overflowed
    int64 and the ValueError ended the emulator's serving thread: no RESET was answered again."""
    with Emulator(LinearRig(RIG)) as em:
        sock = _socket()
        sock.sendto(FrameEncoder().reset(7, 1e11, key=em.key), em.address)  # the unlimited encoder builds it
        assert wait_until(lambda: em.stats.rejected[Reject.VALUE] == 1)
        assert em.error is None and em.stats.sessions == 0
        _start(sock, em, 8)
        sock.close()


def test_the_host_refuses_to_send_a_reset_off_the_rail():
    """Before: UdpRig.reset(0.5) sent it, and the target put the carriage 0.4 m beyond the rail."""
    with Emulator(LinearRig(RIG)) as em:
        host = UdpRig(*em.address, key=em.key, timeout_s=2.0)
        with pytest.raises(ValueError, match="off the rail"):
            host.reset(0.5)
        assert em.stats.sessions == 0
        host.reset(RIG.friction.rail_max_m)  # the rail's end is on it
        host.close()


class _RunawayRig(LinearRig):
    """A LinearRig whose carriage reading jumps to ``x_jump`` (m) at tick ``at``: a position no
    interferometer count of the frame's range (or of int64) can carry."""

    def __init__(self, x_jump: float, at: int = 3):
        super().__init__(RIG, noise=False)
        self.x_jump, self.at = x_jump, at

    def step(self, u_f: float, u_c: float) -> Measurement:
        m = super().step(u_f, u_c)
        if self.tick >= self.at:
            m.x_c = self.x_jump
        return m


@pytest.mark.parametrize("x_jump", [1e11, math.inf, 0.2])
def test_a_position_no_count_can_carry_is_lock_lost_not_a_dead_target(x_jump):
    """Before: x_c = 1e11 m overflowed the int64 count and killed the emulator (ValueError in the
    SENSOR encoder); inf kept reporting the last count as locked; 0.2 m (off the rail) was sent.
    Now the head loses lock (and keeps its last count): the host's supervisor trips lock_lost."""
    with Emulator(_RunawayRig(x_jump)) as em:
        srig = SupervisedRig(UdpRig(*em.address, key=em.key, allow_arm=True, timeout_s=2.0))
        srig.reset()
        srig.arm()
        with pytest.raises(TripError) as e:
            for _ in range(10):
                srig.step(0.0, 0.0)
        assert e.value.trip.reason is TripReason.LOCK_LOST and e.value.trip.tick == 3
        assert em.error is None and em.stats.out_of_range == 1
        assert not em.status & Status.LOCK_C and em.status & Status.LOCK_F
        srig.close()


# -- a second host mid-session ---------------------------------------------------------------------
def test_a_reset_from_another_address_mid_session_is_refused_and_counted():
    """Before: host B's RESET took the session over; host A, mid-run, then tripped `link_lost`
    (no frame within its timeout), which hid what had happened. Now B is refused (counted), A runs
    on undisturbed, and B's error names the likely cause."""
    with Emulator(LinearRig(RIG)) as em:
        a = SupervisedRig(UdpRig(*em.address, key=em.key, allow_arm=True, timeout_s=2.0))
        a.reset()
        a.arm()
        for _ in range(5):
            a.step(0.1, 0.0)
        b = UdpRig(*em.address, key=em.key, reset_timeout_s=0.15, reset_attempts=2)
        with pytest.raises(RigFault) as e:
            b.reset()
        assert e.value.reason is TripReason.LINK_LOST and "another host's live session" in str(e.value)
        assert em.stats.reset_refused == 2  # both attempts
        for _ in range(5):
            a.step(0.1, 0.0)  # A keeps its session: no trip
        assert a.tick == 10 and em.armed and not a.supervisor.tripped
        a.close()  # the DISARM it sends releases the session
        b.reset()
        assert em.stats.sessions == 2 and not em.armed
        b.close()


def test_a_session_whose_host_fell_silent_can_be_taken_over():
    """A crashed host sends no DISARM: after the link timeout its session is released."""
    with Emulator(LinearRig(RIG), link_timeout_s=0.1) as em:
        a = _socket()
        _start(a, em, 1)
        b = _socket()
        b.sendto(FrameEncoder().reset(2, 0.0, key=em.key), em.address)
        assert wait_until(lambda: em.stats.reset_refused == 1)
        sleep(0.15)
        _start(b, em, 3)
        a.close()
        b.close()


# -- retried RESETs -----------------------------------------------------------------------------------
class _SlowHomingRig(LinearRig):
    """A LinearRig whose first reset takes ``delay_s`` (a target homing its carriage)."""

    def __init__(self, delay_s: float):
        self.delay_s = 0.0  # (the construction resets too)
        super().__init__(RIG, noise=False)
        self.delay_s = delay_s

    def reset(self, x_c0: float = 0.0) -> Measurement:
        sleep(self.delay_s)
        self.delay_s = 0.0
        return super().reset(x_c0)


def test_a_target_that_answers_a_reset_late_does_not_start_duplicate_sessions():
    """The host retries its RESET while the target is still busy with the first one. Before: every
    copy carried the same session id, the target restarted the session for each, and the host's
    first step tripped at once ("duplicated sensor frame for tick 0")."""
    with Emulator(_SlowHomingRig(0.3)) as em:
        host = SupervisedRig(UdpRig(*em.address, key=em.key, allow_arm=True, timeout_s=2.0,
                                    reset_timeout_s=0.6, reset_attempts=3))
        host.reset()
        host.arm()
        for _ in range(20):
            host.step(0.1, 0.0)  # no trip
        assert host.tick == 20 and em.armed
        assert em.stats.sessions + em.stats.reset_repeated >= 2  # the RESET was retried
        host.close()


def test_a_duplicated_reset_is_answered_once_and_never_restarts_the_session():
    with Emulator(LinearRig(RIG)) as em:
        sock, enc = _socket(), FrameEncoder()
        key = _start(sock, em, 9)
        sock.sendto(enc.command(9, 0, 0.0, 0.0, key=key), em.address)
        sock.recv(200)  # y[1]
        sock.sendto(enc.reset(9, 0.0, key=em.key), em.address)  # a copy of the RESET (the link, or a replay)
        assert wait_until(lambda: em.stats.reset_repeated == 1)
        assert em.stats.sessions == 1 and em.tick == 1
        sock.settimeout(0.05)
        with pytest.raises(TimeoutError):
            sock.recv(200)  # not answered
        sock.close()


# -- the link watchdog is about the host, not about traffic ----------------------------------------
@pytest.mark.parametrize("junk", ["4 bytes", "another session's command", "garbage from the peer"])
def test_junk_traffic_does_not_keep_a_dead_hosts_outputs_applied(junk):
    """The armed host dies (no DISARM, as after SIGKILL) while datagrams keep arriving every 20 ms.
    Before: the host timeout was checked only when nothing at all arrived for 50 ms, so the target
    stayed armed at the last 2 V / 3 V for as long as the junk came (6.5 s and more)."""
    timeout_s = 0.2
    with Emulator(LinearRig(RIG), link_timeout_s=timeout_s) as em:
        host, enc = _socket(), FrameEncoder()
        key = _start(host, em, 41)
        for n in range(3):
            host.sendto(enc.command(41, n, 2.0, 3.0, int(CommandFlag.ARM), key=key), em.address)
            host.recv(200)  # y[n + 1]
        assert em.armed and em.applied == (2.0, 3.0)
        sender = host if junk == "garbage from the peer" else _socket()
        datagram = {"4 bytes": b"junk",
                    "another session's command": bytes(enc.command(42, 3, 5.0, 5.0, 1, key=key)),
                    "garbage from the peer": b"\x00" * 30}[junk]
        t_dead = perf_counter()
        disarmed_after = None
        while perf_counter() - t_dead < 5 * timeout_s:
            sender.sendto(datagram, em.address)
            if not em.armed and em.applied == (0.0, 0.0):
                disarmed_after = perf_counter() - t_dead
                break
            sleep(0.02)
        assert disarmed_after is not None, (em.armed, em.applied, em.stats)
        if sender is not host:  # (the peer's garbage is a miss each: its miss watchdog may come first)
            assert disarmed_after < timeout_s + 0.1 and em.stats.link_watchdog == 1
            sender.close()
        host.close()


# -- live-socket fuzz: valid CRC, extreme field values ------------------------------------------------
_BODY = {FrameType.SENSOR: "QqqddIIII", FrameType.COMMAND: "QddI", FrameType.RESET: "d",
         FrameType.INFO: "dddIIQ"}  # PROTOCOL.md section 3
_U64 = st.one_of(st.sampled_from([0, 1, 2, 2**31, 2**32 - 1, 2**53 + 1, 2**63 - 1, 2**63, 2**64 - 1]),
                 st.integers(0, 2**64 - 1))
_I64 = st.one_of(st.sampled_from([-(2**63), -1, 0, 1, 2**53 + 1, 2**63 - 1]),
                 st.integers(-(2**63), 2**63 - 1))
_U32 = st.one_of(st.sampled_from([0, 1, 2, 3, 4, 7, 2**8, 2**31, 2**32 - 1]), st.integers(0, 2**32 - 1))
_F64 = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, 1e-300, 0.05, 0.11,
                                  -0.01, 10.0, 10.000001, 1e11, 1e19, -1e308, 1.7976931348623157e308]),
                 st.floats())
_FIELD = {"Q": _U64, "q": _I64, "I": _U32, "d": _F64}


_VALID = {FrameType.SENSOR: (0, 0, 0, 0.0, 0.0, 3, 0, 0, 0), FrameType.COMMAND: (0, 0.1, -0.1, 0),
          FrameType.RESET: (0.05,), FrameType.INFO: (20000.0, 1.25e-9, 2.5e-5, 20, 0, 0)}


@st.composite
def extreme_frames(draw, live_session: int, rig_key: bytes, live_key: bytes):
    """A datagram with a valid CRC: a valid frame of any type (both directions; mostly COMMAND
    and RESET, answering tick 0 of the live session) with some of its fields set to extreme values,
    sometimes of another session, with a wrong length field or cut or padded; tagged mostly with the
    key the target checks (a RESET the rig's, a COMMAND the live session's), else with another."""
    ftype = draw(st.sampled_from([FrameType.COMMAND] * 3 + [FrameType.RESET] * 2
                                 + [FrameType.SENSOR, FrameType.INFO]))
    fmt = _BODY[ftype]
    fields = list(_VALID[ftype])
    if ftype is FrameType.COMMAND:
        fields[3] = draw(st.sampled_from([0, 1, 2, 3, 4, 5, 7]))  # ARM / DISARM / REHOME mixes
    for i in draw(st.sets(st.integers(0, len(fmt) - 1))):
        fields[i] = draw(_FIELD[fmt[i]])
    body = struct.pack("<" + fmt, *fields)
    tagged = ftype in TAGGED
    size = 12 + len(body) + (TAG_SIZE if tagged else 0) + 4
    length = size if draw(st.integers(0, 9)) else draw(st.integers(0, 2**16 - 1))
    session = live_session if draw(st.integers(0, 4)) else draw(_U32)
    head = struct.pack("<4sBBHI", MAGIC, VERSION, int(ftype), length, session) + body
    if tagged:
        key = (rig_key if ftype is FrameType.RESET else live_key) if draw(st.integers(0, 4)) else bytes(32)
        head += tag(key, head)
    raw = head + struct.pack("<I", zlib.crc32(head))
    cut = len(raw) if draw(st.integers(0, 9)) else draw(st.integers(0, len(raw) + 8))
    return raw[:cut] + bytes(max(0, cut - len(raw)))


@pytest.fixture(scope="module")
def fuzz_target():
    """One lock-step emulator for every example. At the end: the serving thread never failed, and
    the corpus exercised the checks behind the CRC (value, type and length rejects, commands)."""
    em = Emulator(LinearRig(RIG), link_timeout_s=60.0).start()
    sock = _socket()
    yield em, sock
    sock.close()
    em.stop()  # raises if the serving thread failed
    rej = em.stats.rejected
    assert rej[Reject.VALUE] > 0 and rej[Reject.TYPE] > 0 and rej[Reject.LENGTH] > 0, rej
    assert em.stats.commands > 0 and em.stats.sessions > 0 and em.stats.unauthenticated > 0


_FRESH_SESSIONS = itertools.count(0xC0DE0000)  # ids the drawn frames hardly ever carry


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_valid_crc_frames_with_extreme_values_never_stop_the_target(fuzz_target, data):
    """Lock-step emulator, one host socket: after every datagram the target is alive and answers
    a valid RESET with INFO and y[0]. Before: a RESET with x_c0 = 1e11 (or any |x_c0| > 1.2e10 m)
    ended the serving thread."""
    em, sock = fuzz_target
    session = next(_FRESH_SESSIONS)  # a target never restarts a session id it served
    key = _start(sock, em, session)
    raw = data.draw(extreme_frames(session, em.key, key), label="datagram")
    sock.sendto(raw, em.address)
    sleep(0.001)
    sock.settimeout(0.0)
    try:
        while True:
            sock.recv(200)  # whatever it answered (y[1], an INFO) before the next RESET
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(2.0)
    assert em.error is None
    _start(sock, em, next(_FRESH_SESSIONS))
    assert em.error is None
