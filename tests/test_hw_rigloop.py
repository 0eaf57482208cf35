"""The compiled host rig loop (hw/rigloop.py) against the lock-step emulator on loopback: the same
rows, stops and messages as the Python engine with SupervisedRig(UdpRig); every fault ends at 0 V
within the tick; the frame codec (hw/frames_kernel.py) bit for bit as zlib, hmac and
hw.protocol."""

from __future__ import annotations

import hmac
import math
import os
import re
import signal
import struct
import threading
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit, types

from dsa_mj.control.dsa import DSAController
from dsa_mj.control.errors import non_finite_command
from dsa_mj.control.kernel import STEP_SIGNATURE, ControllerKernel, CtrlStatus
from dsa_mj.loop import LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.runtime.interrupts import request_stop
from dsa_mj.sim.linear_rig import LinearRig
from dsa_mj.trajectory.moves import tr1
from hw import driver, riglink, rigloop
from hw import frames_kernel as fk
from hw.ccall import c_function
from hw.driver import UdpRig
from hw.emulator import Emulator
from hw.faults import Fault, FaultKind
from hw.protocol import (
    MAGIC,
    UNLIMITED,
    VERSION,
    FrameDecoder,
    FrameEncoder,
    FrameError,
    FrameLimits,
    FrameType,
    Reject,
)
from hw.realtime import monotonic_ns
from hw.safety import SafetyLimits, SupervisedRig, Supervisor

RIG = RigParams.default()
LIMITS = LoopLimits.from_rig(RIG)


@pytest.fixture(scope="module", autouse=True)
def compiled():
    rigloop.compile_kernel()  # once for the module (ctypes calls: not cacheable)


# -- a controller the tests define: any compiled step runs in the rig loop ------------------------
@njit(STEP_SIGNATURE, cache=True)
def pd_step(coef, state, x_f, r, r_d, r_dd):
    """u_f = kp (r - x_f), u_c = kc (r - x_f); coef[2] > 0: at that step the command is NaN with
    status coef[3] (OK or BAD_OUTPUT)."""
    if not (math.isfinite(x_f) and math.isfinite(r)):
        return CtrlStatus.BAD_INPUT, 0.0, 0.0
    n = state[0]
    state[0] = n + 1.0
    e = r - x_f
    u_f, u_c = coef[0] * e + coef[4], coef[1] * e
    if coef[2] > 0 and n == coef[2]:
        return int(coef[3]), np.nan, u_c
    return CtrlStatus.OK, u_f, u_c


class PdController:
    """The test's controller on both engines: Python calls the same kernel."""

    r_c = sigma = xhat_c = math.nan  # not recorded (NO_SLOT)

    def __init__(self, kp=20.0, kc=2.0, nan_at=-1, nan_status=CtrlStatus.OK, u_f0=0.0):
        self.coef = np.array([kp, kc, float(nan_at), float(nan_status), u_f0])
        self.state = np.zeros(1)

    def controller_kernel(self):  # its step count recorded as a signal of its own
        return ControllerKernel(pd_step, self.coef, self.state, extra_signals=(("steps", "", 0),))

    def reset(self, x_f0=0.0):
        self.state[:] = 0.0

    def step(self, x_f, r, r_d, r_dd):
        status, u_f, u_c = pd_step(self.coef, self.state, x_f, r, r_d, r_dd)
        if status == CtrlStatus.BAD_OUTPUT:
            raise non_finite_command(int(self.state[0]) - 1, u_f, u_c)
        return u_f, u_c


def _run(engine, controller, duration_s=0.1, faults=(), supervisor=None, timeout_s=2.0, **kw):
    """One run on a fresh lock-step emulator; (result, the supervised rig, the emulator's state
    after the run: armed, applied)."""
    with Emulator(LinearRig(RIG, seed=3), faults=list(faults), seed=1) as em:
        udp = UdpRig(*em.address, key=em.key, params=RIG, allow_arm=True, timeout_s=timeout_s)
        srig = SupervisedRig(udp, supervisor, realtime=False)
        try:
            res = run_loop(srig, controller, tr1(t0_s=0.005), duration_s, LIMITS, arm=True, engine=engine,
                           **kw)
            _wait_for(lambda: not em.armed)
            after = (em.armed, em.applied)
        finally:
            srig.close()
    return res, srig, after


def _wait_for(cond, timeout_s=2.0):
    ev = threading.Event()
    for _ in range(int(timeout_s / 0.01)):
        if cond():
            return
        ev.wait(0.01)


def _same_rows(a, b):
    assert a.ticks == b.ticks
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)  # NaN == NaN here, bit for bit


def test_the_compiled_rig_loop_is_the_python_engine_bit_for_bit(design):
    """fast_positioning's controller (the paper's DSAController) over the start of Tr1."""
    py, srig_py, _ = _run("python", DSAController(design))
    co, srig_co, after = _run("compiled", DSAController(design))
    assert py.reason is co.reason is StopReason.COMPLETED and co.ticks == 2000
    _same_rows(py, co)
    assert np.ptp(co["u_c"]) > 0 and np.ptp(co["x_c"]) > 0  # the carriage was driven and moved
    assert after == (False, (0.0, 0.0))  # disarmed at 0 V at the end
    a, b = srig_py.inner, srig_co.inner
    assert (a.tick, a.status, a.missed_total, a.applied) == (b.tick, b.status, b.missed_total, b.applied)
    assert (a.stats.received, a.stats.bad_frames, a.stats.lost) == (b.stats.received, b.stats.bad_frames,
                                                                    b.stats.lost)
    assert srig_co.tick == b.tick == 2000 and srig_co.supervisor.trip is None


def test_an_unknown_controller_kernel_runs_and_a_nan_command_trips_to_zero_within_the_tick():
    py, _, _ = _run("python", PdController(nan_at=300))
    co, srig, after = _run("compiled", PdController(nan_at=300))
    _same_rows(py, co)
    assert (py.reason, py.message) == (co.reason, co.message)
    assert co.reason is StopReason.SUPERVISOR_TRIP and co.ticks == 301
    np.testing.assert_array_equal(co.controller_signals["steps"], np.arange(1, 302))  # after each step
    np.testing.assert_array_equal(co.controller_signals["steps"], py.controller_signals["steps"])
    trip = srig.supervisor.trip
    assert trip.reason.value == "not_finite" and trip.tick == 300  # the tick of the NaN
    assert after == (False, (0.0, 0.0))


def test_a_command_the_controller_calls_non_finite_stops_the_run():
    py, _, _ = _run("python", PdController(nan_at=200, nan_status=CtrlStatus.BAD_OUTPUT))
    co, _, after = _run("compiled", PdController(nan_at=200, nan_status=CtrlStatus.BAD_OUTPUT))
    _same_rows(py, co)
    assert (co.reason, co.ticks) == (StopReason.NON_FINITE, 200) and co.message == py.message
    assert after == (False, (0.0, 0.0))


@pytest.mark.parametrize("fault", [Fault(FaultKind.LOCK_LOSS, 400), Fault(FaultKind.CORRUPT, 400),
                                   Fault(FaultKind.DROP, 400), Fault(FaultKind.DUPLICATE, 400)],
                         ids=lambda f: f.kind.value)
def test_faults_stop_the_compiled_loop_as_the_python_engine(fault):
    py, _, _ = _run("python", PdController(), faults=[fault])
    co, _, after = _run("compiled", PdController(), faults=[fault])
    assert (co.reason, co.message) == (py.reason, py.message)
    assert co.reason in (StopReason.LOCK_LOSS, StopReason.SUPERVISOR_TRIP)
    if fault.kind is FaultKind.DUPLICATE:
        # a race in either engine: the copy of y[400] is seen behind y[400] (the drain after it, tick
        # 399's step) or ahead of y[401] (tick 400's): 400 or 401 ticks, the same words
        assert {co.ticks, py.ticks} <= {400, 401} and "duplicated sensor frame for tick 400" in co.message
        n = min(co.ticks, py.ticks)
        for name in co.signals:
            np.testing.assert_array_equal(co[name][:n], py[name][:n], err_msg=name)
    else:
        _same_rows(py, co)
        assert co.ticks in (400, 401)
    assert after == (False, (0.0, 0.0))


@njit(STEP_SIGNATURE, cache=True)
def stalling_step(coef, state, x_f, r, r_d, r_dd):
    """pd_step's law plus u_f0 = coef[4] (the lens swings: x_f moves); at step coef[2] the host stalls:
    it busy-waits coef[3] ns before answering. state: the steps taken, the x_f of the last, u_f as
    applied (the slot the loop corrects when the rig held its outputs), its value as this step found it."""
    n = state[0]
    state[0] = n + 1.0
    state[1] = x_f
    state[3] = state[2]
    if n == coef[2]:
        ts = np.zeros(2, dtype=np.int64)
        t_end = monotonic_ns(ts) + coef[3]
        while monotonic_ns(ts) < t_end:
            pass
    e = r - x_f
    state[2] = coef[0] * e + coef[4]
    return CtrlStatus.OK, state[2], coef[1] * e


class StallingController(PdController):
    """The host stalls for ``stall_s`` at step ``at`` (a VM's stall, a page fault, another task)."""

    def __init__(self, at: int, stall_s: float):
        self.coef = np.array([20.0, 2.0, float(at), stall_s * 1e9, 0.5])
        self.state = np.zeros(4)

    def controller_kernel(self):
        return ControllerKernel(stalling_step, self.coef, self.state, slot_u_f_applied=2,
                                extra_signals=(("steps", "", 0), ("x_f_seen", "m", 1),
                                               ("u_f_applied_seen", "V", 3)))


def test_a_host_that_fell_behind_trips_unless_a_timing_study_lets_it_catch_up():
    """A wallclock target and a host that stalls 5 ms (up to 100 ticks) at step 400. Strict (the
    default): the host finds frames queued behind y[n], it fell behind, and trips; so it does with
    behind_max below the stall. With behind_max and the miss limits above it the compiled loop
    catches up and runs to the end: the controller steps on every tick, on the y[m] the rig
    measured, those it never answered too (it keeps the rig's time); their rows hold the x_f, x_c
    and the DAC outputs the rig reported there (the command held), r along the move; the link
    counted them late. (Generous limits: this machine's own stalls come on top.)"""
    limit = 4000  # 200 ms of misses: far above the test's stall and this VM's (1-6 ms)

    def run(behind_max, sup):
        with Emulator(LinearRig(RIG, seed=3), mode="wallclock", miss_limit=limit, seed=1) as em:
            udp = UdpRig(*em.address, key=em.key, params=RIG, allow_arm=True, behind_max=behind_max)
            # the rig loop's thread on a CPU of its own (the emulator's thread on another, mostly):
            # two busy-polling threads sharing one CPU take turns of milliseconds
            srig = SupervisedRig(udp, sup, realtime=False, cpu=max(os.sched_getaffinity(0)))
            try:
                res = run_loop(srig, StallingController(400, 5e-3), tr1(t0_s=0.005), 0.1, LIMITS, arm=True,
                               engine="compiled")
                _wait_for(lambda: not em.armed)
                return res, srig, (em.armed, em.applied)
            finally:
                srig.close()

    for behind_max in (0, 10):  # strict; and a stall of ~100 ticks beyond 10
        short, _, after = run(behind_max, Supervisor(SafetyLimits.from_rig(RIG, max_missed_run=limit)))
        assert short.reason is StopReason.SUPERVISOR_TRIP and "the host fell behind" in short.message
        assert short.ticks <= 412 and after == (False, (0.0, 0.0))

    caught, srig, after = run(limit - 1, Supervisor(SafetyLimits.from_rig(RIG, max_missed_run=limit)))
    assert caught.reason is StopReason.COMPLETED and caught.ticks == 2000, caught.message
    steps = caught.controller_signals["steps"]
    np.testing.assert_array_equal(steps, np.arange(1, 2001))  # one step per tick: none skipped
    x_f = caught["x_f_meas"]  # x_f as the rig measured it (the frames the host drained): no jump
    np.testing.assert_array_equal(caught.controller_signals["x_f_seen"], x_f)  # each step on its y[m]
    # and each step took as applied over the tick before what the record says the rig applied
    # there: the command it sent, or over the ticks never answered (and the one answered late) the
    # outputs the target held
    np.testing.assert_array_equal(caught.controller_signals["u_f_applied_seen"][1:], caught["u_f"][:-1])
    # rows of ticks never answered (the stall's, and any of this VM's own): the command held
    held = np.flatnonzero((np.diff(caught["u_f"]) == 0) & (np.diff(caught["u_c"]) == 0)) + 1
    assert np.any((held > 400) & (held <= 402)), held[:20]  # the ticks the stall at step 400 held up
    for name in ("u_f", "u_c"):  # the DAC outputs the target reported: inside the DAC's range
        assert np.all(np.abs(caught[name][held]) <= RIG.dac.range_V), name
    assert np.unique(x_f[held]).size > 1 and np.unique(caught["x_c"][held]).size > 1
    assert np.max(np.abs(np.diff(x_f))) * RIG.fs_hz <= RIG.sensor.v_max_m_per_s
    np.testing.assert_array_equal(caught["e"], caught["r"] - x_f)
    r = tr1(t0_s=0.005).evaluate(np.arange(2000) / RIG.fs_hz)[0]
    np.testing.assert_allclose(caught["r"], r, rtol=0, atol=1e-12)  # held rows too: r along the move
    assert after == (False, (0.0, 0.0))
    timing = srig.timing  # what result.json reports of the run: the stall counted (in one catch-up or
    # a few catch-ups: the VM's own stalls split it)
    assert 1 <= timing["catch_ups"] <= timing["ticks_never_answered"]
    assert 1 <= timing["longest_catch_up_ticks"] <= timing["ticks_never_answered"]
    # the rows held: the ticks never answered and, of each catch-up, the tick answered too late
    assert srig.inner.stats.late == timing["ticks_never_answered"]
    assert timing["ticks_never_answered"] + timing["catch_ups"] >= held.size
    assert timing["target_missed"] >= timing["ticks_never_answered"]


def test_a_timing_study_sizes_the_receive_buffer_for_the_frames_of_a_stall():
    """Frames a stall leaves queued must fit the socket's buffer, else they are lost (and trip as
    lost): behind_max frames get room, as far as net.core.rmem_max allows; strict keeps the default."""
    key = bytes(32)
    strict = UdpRig("127.0.0.1", 9, key=key, params=RIG)
    try:
        with open("/proc/sys/net/core/rmem_max") as f:
            rmem_max = int(f.read())
    except OSError:
        pytest.skip("no /proc/sys/net/core/rmem_max")
    study = UdpRig("127.0.0.1", 9, key=key, params=RIG, behind_max=1000)
    try:
        want = (1000 + driver.RCVBUF_SPARE_FRAMES) * driver.RCVBUF_BYTES_PER_FRAME  # 2.2 MB
        assert study.rcvbuf_bytes >= min(want, rmem_max), (study.rcvbuf_bytes, rmem_max)
        assert study.rcvbuf_bytes >= strict.rcvbuf_bytes
    finally:
        study.close()
        strict.close()


def test_stroke_trips_at_zero_volts():
    """A 1 um stroke limit: a 1 V fine command deflects the lens past it within a few ms."""
    def sup():
        return Supervisor(SafetyLimits.from_rig(RIG, stroke_margin_m=RIG.fine.stroke_m - 1e-6))

    py, _, _ = _run("python", PdController(u_f0=1.0), duration_s=0.05, supervisor=sup())
    co, srig, after = _run("compiled", PdController(u_f0=1.0), duration_s=0.05, supervisor=sup())
    _same_rows(py, co)
    assert co.reason is StopReason.SUPERVISOR_TRIP and co.message == py.message
    assert srig.supervisor.trip.reason.value == "stroke" and co.ticks < 1000
    assert after == (False, (0.0, 0.0))


def test_link_lost_trips_and_says_so():
    py, _, _ = _run("python", PdController(), faults=[Fault(FaultKind.SILENT, 300)], timeout_s=0.2)
    co, srig, _ = _run("compiled", PdController(), faults=[Fault(FaultKind.SILENT, 300)], timeout_s=0.2)
    _same_rows(py, co)
    assert co.reason is py.reason is StopReason.SUPERVISOR_TRIP
    assert re.sub(r":\d+ ", ":PORT ", co.message) == re.sub(r":\d+ ", ":PORT ", py.message)  # two emulators
    assert srig.supervisor.trip.reason.value == "link_lost" and "for 0.2 s after tick 299" in co.message


@pytest.mark.parametrize("how", ["sigint", "request"])
def test_ctrl_c_ends_the_compiled_run_disarmed(how):
    """SIGINT (held by the loop's shield) or a stop request (dsa_mj.runtime.interrupts.request_stop),
    at the first progress line (the main thread's, while the kernel runs): the main thread sets the
    stop flag, the kernel stops at its next tick and leaves the target at 0 V."""
    lines = []

    def progress(line):
        lines.append(line)
        if how == "sigint":
            os.kill(os.getpid(), signal.SIGINT)
        else:
            request_stop(signal.SIGINT)

    try:
        co, _, after = _run("compiled", PdController(), duration_s=2.0, progress=progress,
                            progress_every_s=0.01)
    finally:
        request_stop(None)
    assert lines[0] == "t = 0.01 / 2.00 s"
    assert co.reason is StopReason.INTERRUPTED and 200 <= co.ticks < 40000
    assert co.message == f"interrupted at tick {co.ticks}"
    assert np.all(np.isfinite(co["u_f"]))
    assert after == (False, (0.0, 0.0))


_c_kill = c_function("kill", types.int32, types.int32, types.int32)
_c_getpid = c_function("getpid", types.int32)


@njit(STEP_SIGNATURE, cache=True)
def signalling_step(coef, state, x_f, r, r_d, r_dd):
    """pd_step's law; at step coef[2] it sends this process SIGINT (as Ctrl-C would)."""
    n = state[0]
    state[0] = n + 1.0
    if n == coef[2]:
        _c_kill(_c_getpid(), 2)
    e = r - x_f
    return CtrlStatus.OK, coef[0] * e, coef[1] * e


class SignallingController(PdController):
    def __init__(self, at: int):
        self.coef = np.array([20.0, 2.0, float(at)])
        self.state = np.zeros(1)

    def controller_kernel(self):
        return ControllerKernel(signalling_step, self.coef, self.state)


def test_a_signal_stops_the_kernel_at_once_not_at_the_main_threads_next_look(monkeypatch):
    """The main thread blocks between its looks at the kernel (here a minute: far beyond the run);
    SIGINT arriving while the kernel runs sets its stop flag from the signal handler itself, so the
    kernel stops within a few ticks of it, disarmed. Were the flag set only at the main thread's next
    look, the run would have completed."""
    monkeypatch.setattr(rigloop, "POLL_S", 60.0)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # the suite may run with it ignored
    try:
        co, _, after = _run("compiled", SignallingController(at=1000), duration_s=1.0)
    finally:
        signal.signal(signal.SIGINT, before)
    assert co.reason is StopReason.INTERRUPTED, co.message
    assert 1000 < co.ticks <= 3000 and after == (False, (0.0, 0.0))


# -- the codec, bit for bit --------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=1, max_size=64), st.integers(1, 2**32 - 1), st.integers(0, 2**63 - 1),
       st.floats(allow_nan=False, allow_infinity=False), st.floats(allow_nan=False, allow_infinity=False),
       st.integers(0, 7))
def test_the_command_frame_is_the_encoders(key, session, tick, u_f, u_c, flags):
    tx = np.zeros(fk.COMMAND_SIZE, dtype=np.uint8)
    fk.encode_command(tx, fk.hmac_key(key), *fk.scratch(), session, tick, u_f, u_c, flags)
    assert bytes(tx) == bytes(FrameEncoder().command(session, tick, u_f, u_c, flags, key=key))
    assert bytes(tx[fk.C_TAG:fk.C_CRC]) == hmac.digest(key, bytes(tx[:fk.C_TAG]), "sha256")[:16]


_LIMITS = FrameLimits.from_rig(RIG)
_ENC = FrameEncoder()


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), st.integers(-2**40, 2**40),
       st.integers(-2**40, 2**40),
       st.floats(-20, 20) | st.just(math.nan), st.integers(0, 2**9), st.integers(0, 30), st.integers(0, 30),
       st.integers(0, 71), st.integers(0, 7), st.booleans())
def test_the_sensor_decoder_is_the_protocols(session, tick, cf, cc, u_f, status, run, total, byte, bit, flip):
    """The same accept / reject (and reason) and fields as hw.protocol.FrameDecoder, also for frames
    with a flipped bit (wrong session, CRC, magic, ...)."""
    frame = bytearray(72)
    struct.pack_into("<4sBBHIQqqddIIII", frame, 0, MAGIC, VERSION, 1, 72, session, tick, cf, cc, u_f, 0.5,
                     status, run, total, 3)
    struct.pack_into("<I", frame, 68, zlib.crc32(frame[:68]))
    if flip:
        frame[byte] ^= 1 << bit
    dec = FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), limits=_LIMITS)
    try:
        f = dec.decode(bytes(frame))
        want = fk.RX_SENSOR
    except FrameError as e:
        f, want = None, fk.REJECT_BASE + list(Reject).index(e.reason)
    rx = np.frombuffer(bytes(frame), dtype=np.uint8).copy()
    rx_i, rx_f = np.zeros(len(fk.RxFrame), dtype=np.int64), np.zeros(len(fk.RxFloat))
    lim_i, v_max = fk.decode_limits(_LIMITS)
    assert fk.decode_host(rx, 72, lim_i, v_max, rx_i, rx_f) == want
    if f is not None:
        assert list(rx_i) == [f.session, f.tick, f.counts_f, f.counts_c, f.status, f.missed_run,
                              f.missed_total, f.rejected_total]
        assert (rx_f[0], rx_f[1]) == (f.u_f, f.u_c)


def test_a_frame_of_another_session_is_ignored_and_counted():
    la = rigloop.LinkArrays.new(fd=-1, session=7, session_key=bytes(32), limits=UNLIMITED)
    rx_i, rx_f = np.zeros(len(fk.RxFrame), dtype=np.int64), np.zeros(len(fk.RxFloat))
    for session, want in ((8, 0), (7, 1)):
        raw = bytes(_ENC.sensor(session, 5, 1, 2, 0.0, 0.0, 3, 0, 0, 0))
        la.rx[:len(raw)] = np.frombuffer(raw, dtype=np.uint8)
        assert riglink.take_frame(la.link, la.rejects, la.rx, len(raw), la.lim_i, la.flt, rx_i, rx_f) == want
    assert la.link[rigloop.Link.STALE_SESSION] == 1 and la.link[rigloop.Link.RECEIVED] == 2
