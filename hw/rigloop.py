"""The compiled host rig loop: a whole armed run over the UDP link in one numba kernel (nogil).

Per tick n, the Python engine's order (dsa_mj/loop/python.py with hw.safety.SupervisedRig around
hw.driver.UdpRig; the timing contract, dsa_mj/rig.py), with no interpreter work:

1. stop if the main thread set the stop flag (SIGINT / SIGTERM) or y[n] lost x_f lock;
2. u[n] = the controller's step (any compiled controller: a first-class function of type
   dsa_mj.control.kernel.STEP_TYPE); a non-finite input or command stops the run;
3. the row of dsa_mj.loop.signals.Signal for tick n; stop on a coarse force held at its limit;
4. the supervisor's checks on y[n] and u[n] (hw/supervise.py: the kernels hw.safety.Supervisor
   runs), a trip zeroes the command and DISARMs the target with it;
5. encode the COMMAND (HMAC tag, CRC32: hw/frames_kernel.py), send it, busy-poll (recv with
   MSG_DONTWAIT, up to UdpRig.timeout_s) for y[n+1]: decoded and checked as hw.protocol's
   decoder does, frames of another session ignored, lost / duplicated / late frames as UdpRig
   (``strict``); a trip or a link fault ends the run (every trip: a SupervisedRig with
   ``raise_on_trip=False`` runs on the Python engine). Unlike UdpRig, an ICMP refusal of our
   datagrams (nothing listens) is not told apart from silence: LINK_LOST after the timeout. A
   host that fell behind while armed (y[n+1] and newer queued) trips, or, within
   UdpRig.behind_max (timing studies), catches up: the controller steps through each tick it
   never answered, on the frames queued (its estimator and integrators keep the rig's time, and its
   applied-command slots get the outputs the target held), each is checked and recorded as every
   tick is (:func:`_held_rows`), and the newest is answered;
6. stop if |x_f - x_c| >= stroke.

Every way out of the kernel (the end, a stop, a trip, a link fault, an interrupt) sends a DISARM
at 0 V first (UdpRig.zero_outputs' frame), within the tick. The caller
(hw.safety.SupervisedRig.run_compiled) words the reason from the arrays: the same Trip, RigFault
and StopReason as the Python path.

Threads (:func:`run`): the kernel runs in a worker thread, which asks for real-time scheduling
(hw/realtime.py) for itself and gives SCHED_FIFO back afterwards; SIGINT / SIGTERM (held:
dsa_mj.runtime.interrupts.shielded) set the stop flag the moment they arrive (on_interrupt), and the
kernel reads it every tick; the main thread looks at the shared ``ctl`` array every POLL_S (it
blocks in between: on a machine of few cores its wake-ups would be the loop's stalls): it hands
finished blocks of rows to the block recorder, reports progress and passes on a stop another thread
requested. With a CPU for the loop, the process's other threads are kept off it for the run.

The kernel calls the C library by symbol name (hw/ccall.py), so numba caches it: it compiles once per
install (~20 s on the project's 2-core VM) and loads in ~1 s after, when :func:`compile_kernel` is
first called in a process (run_loop calls it, through SupervisedRig.prepare_compiled_loop, before the
rig is reset or armed); ``compile_s`` says how long that took.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, replace

import numpy as np
from numba import njit, types

from dsa_mj.control.kernel import NO_SLOT, STEP_TYPE, ControllerKernel, CtrlStatus
from dsa_mj.kernels.slots import Slots
from dsa_mj.loop.rows import write_row
from dsa_mj.loop.signals import LoopJob, Signal
from dsa_mj.runtime.interrupts import on_interrupt, shielded, stop_requested
from hw import frames_kernel as fk
from hw import supervise as sv
from hw.ccall import flush_stale
from hw.protocol import UNLIMITED, CommandFlag, Status
from hw.realtime import (
    Scheduling,
    cpu_kept_free,
    lock_memory,
    monotonic_ns,
    pin_cpu,
    release_realtime,
    request_realtime,
)
from hw.riglink import (  # noqa: F401  (re-exported: hw.driver and hw.safety read them here too)
    F_DUPLICATE,
    F_HOST_LATE,
    F_LOST,
    F_MALFORMED,
    F_OUT_OF_ORDER,
    F_SEND_REFUSED,
    F_SKIPPED,
    F_TARGET_REJECTED,
    F_TIMEOUT,
    Link,
    LinkArrays,
    LinkFault,
    LinkFloat,
    await_sensor,
    send_command,
    set_fault,
)

#: the main thread's wait between looks at the shared array (rows to the recorder, progress, a stop
#: requested by another thread), s; a signal sets the kernel's stop flag at once (on_interrupt)
POLL_S = 0.05


class RunEnd(Slots):
    """Why the kernel returned (``ctl[END]``; the tick in ``ctl[END_TICK]``)."""

    COMPLETED = "every tick ran"
    INTERRUPTED = "the stop flag was set (SIGINT / SIGTERM): stopped before tick n"
    LOCK_LOSS = "y[n] reports the control interferometer without lock"
    BAD_INPUT = "the controller got a non-finite input at tick n"
    BAD_OUTPUT = "the controller's command at tick n is not finite"
    FORCE_SATURATION = "the coarse force sat at its limit too long (tick n recorded)"
    END_STOP = "|x_f - x_c| >= stroke in y[n]"
    TRIP = "the supervisor tripped at tick n: the zero command went out, y[n+1] came back"
    FAULT = "a link fault at tick n (link[FAULT]): the supervisor is tripped"


class Ctl(Slots):
    """``ctl``: shared between the kernel and the main thread (int64)."""

    STOP = "set by the main thread: stop before the next tick"
    ROWS = "rows final in job.out (ticks 0 .. ROWS-1)"
    PASSED = "ticks whose step and checks are done (progress)"
    END = "RunEnd, when the kernel returned"
    END_TICK = "the tick n of the end"
    SUP_TRIPS = "supervisor trips the kernel recorded (each absorbed into a Trip)"
    CATCH_UPS = "times the host fell behind while armed and caught up (within UdpRig.behind_max)"
    HELD = "ticks the host never answered (the target held its outputs), over every catch-up"
    MOST_BEHIND = "the longest catch-up, ticks"


# plain ints in the kernels (an IntEnum member does not store into an array)
(E_COMPLETED, E_INTERRUPTED, E_LOCK_LOSS, E_BAD_INPUT, E_BAD_OUTPUT, E_FORCE_SATURATION, E_END_STOP, E_TRIP,
 E_FAULT) = (int(e) for e in RunEnd)


# -- the kernel's pieces ------------------------------------------------------------------------
_OK, _BAD_INPUT, _BAD_OUTPUT = int(CtrlStatus.OK), int(CtrlStatus.BAD_INPUT), int(CtrlStatus.BAD_OUTPUT)
_LOCK_F, _LOCK_C = int(Status.LOCK_F), int(Status.LOCK_C)
_ARM, _DISARM = int(CommandFlag.ARM), int(CommandFlag.DISARM)
_SIG = tuple(int(s) for s in Signal)
_N_RX_I, _N_RX_F = len(fk.RxFrame), len(fk.RxFloat)
assert _SIG == tuple(range(len(Signal)))


@njit(nogil=True, cache=True)
def _set_applied(cst, applied, u_f, u_c):
    if applied[0] != NO_SLOT:
        cst[applied[0]] = u_f
    if applied[1] != NO_SLOT:
        cst[applied[1]] = u_c


@njit(nogil=True, cache=True)
def _held_rows(step, coef, cst, slots, applied, extra_slots, out, extra_out, n, skipped, tick, r_arr, rd_arr,
               rdd_arr, held_i, held_u, sup_lim, sup_st, ctl, flt, sat):
    """The ticks n+1 .. n+skipped the host fell behind on (never answered: the target held its
    outputs). Each is caught up on and checked as every tick is: x_f lock, the stroke, the
    controller's step on y[m] and r[m] (its estimator and integrators keep the rig's time; the
    command it computes is never sent; the controller's applied-command slots, ``applied``, get what
    the target did apply, so that its estimator is fed the rig's input), the target's reports, the
    supervisor's checks on the outputs the target held (stuck sensor, saturation), the coarse force's
    saturation. Their rows: y[m] as the rig measured it, the controller's signals of its step, and
    the DAC outputs the target reports for u; row n's u too (the command of tick n came late).
    Returns (end, end_tick, sat): end -1 when every one passed."""
    n_ticks = out.shape[1]
    stroke, sat_limit = flt[LinkFloat.STROKE], flt[LinkFloat.SAT_LIMIT]
    sat_max = flt[LinkFloat.SAT_TICKS_MAX]
    out[Signal.u_f, n], out[Signal.u_c, n] = flt[LinkFloat.BEHIND_U_F], flt[LinkFloat.BEHIND_U_C]
    _set_applied(cst, applied, flt[LinkFloat.BEHIND_U_F], flt[LinkFloat.BEHIND_U_C])
    for m in range(n + 1, min(n + skipped, n_ticks - 1) + 1):
        i = m - n - 1
        status, missed = held_i[0, i], held_i[1, i]
        x_f_m, x_c_m = out[Signal.x_f_meas, m], out[Signal.x_c, m]
        u_f_m, u_c_m = held_u[0, i], held_u[1, i]
        tick_m = tick + (m - n)
        if not status & _LOCK_F:
            return E_LOCK_LOSS, m, sat
        if abs(x_f_m - x_c_m) >= stroke:
            return E_END_STOP, m, sat
        code, u_f_c, u_c_c = step(coef, cst, x_f_m, r_arr[m], rd_arr[m], rdd_arr[m])
        if code != _OK:
            flt[LinkFloat.STOP_U_F], flt[LinkFloat.STOP_U_C] = u_f_c, u_c_c
            flt[LinkFloat.X_F] = x_f_m  # the input of the stopping step, for its message
            return (E_BAD_INPUT if code == _BAD_INPUT else E_BAD_OUTPUT), m, sat
        _set_applied(cst, applied, u_f_m, u_c_m)
        write_row(out, extra_out, m, cst, slots, extra_slots, r_arr[m], x_f_m, x_f_m, x_c_m, u_f_m, u_c_m)
        ctl[Ctl.ROWS] = m + 1
        tripped = sv.observe_target(sup_lim, sup_st, tick_m, status, missed) != sv.C_NONE
        code, _, _ = sv.filter_command(sup_lim, sup_st, tick_m, tick_m, x_f_m, x_c_m, True,
                                       (status & _LOCK_C) != 0, u_f_m, u_c_m)
        if tripped or code != sv.C_NONE:
            ctl[Ctl.SUP_TRIPS] += 1
            return E_TRIP, m, sat
        if abs(u_c_m) >= sat_limit:
            sat += 1.0
            if sat > sat_max:
                return E_FORCE_SATURATION, m, sat
        else:
            sat = 0.0
    return -1, 0, sat


def _run_rig(step, coef, cst, slots, applied, extra_slots, extra_out, r_arr, rd_arr, rdd_arr, ff, out, ctl,
             link, rejects, flt, sup_lim, sup_st, lim_i, hk, rx, tx, times):
    """The run (see the module docstring); returns the RunEnd (also in ctl[END]). extra_slots: the
    state slots of the controller's declared signals, written to extra_out (len(extra_slots), ticks)
    after each step, with the row. ff: (2, ticks) the learned feedforward added to the controller's
    u_f (row 0) and u_c (row 1), V (dsa_mj/loop/feedforward.py), before the supervisor's checks."""
    ts = np.zeros(2, dtype=np.int64)
    ctx = np.zeros(fk.CTX_BYTES, dtype=np.uint8)
    dig = np.zeros(fk.DIGEST_BYTES, dtype=np.uint8)
    rx_i = np.zeros(_N_RX_I, dtype=np.int64)
    rx_f = np.zeros(_N_RX_F)
    n_ticks = out.shape[1]
    keep_times = times.shape[1] >= n_ticks
    stroke, sat_limit = flt[LinkFloat.STROKE], flt[LinkFloat.SAT_LIMIT]
    sat_max = flt[LinkFloat.SAT_TICKS_MAX]
    sat = 0.0
    end, end_tick = E_COMPLETED, n_ticks
    behind_max = link[Link.BEHIND_MAX]
    held_i = np.zeros((2, behind_max + 1), dtype=np.int64)  # await_sensor: the frames superseded
    held_u = np.zeros((2, behind_max + 1))
    n = 0
    while n < n_ticks:
        if ctl[Ctl.STOP] != 0:
            end, end_tick = E_INTERRUPTED, n
            break
        status_n = link[Link.STATUS]
        if not status_n & _LOCK_F:
            end, end_tick = E_LOCK_LOSS, n
            break
        r = r_arr[n]
        x_f_meas = flt[LinkFloat.X_F]
        status, u_f, u_c = step(coef, cst, x_f_meas, r, rd_arr[n], rdd_arr[n])
        if status != _OK:
            flt[LinkFloat.STOP_U_F], flt[LinkFloat.STOP_U_C] = u_f, u_c
            end, end_tick = (E_BAD_INPUT if status == _BAD_INPUT else E_BAD_OUTPUT), n
            break
        u_f += ff[0, n]
        u_c += ff[1, n]
        x_c = flt[LinkFloat.X_C]
        # a lab rig: the two interferometers are the truth there is (x_f = x_f_meas)
        write_row(out, extra_out, n, cst, slots, extra_slots, r, x_f_meas, x_f_meas, x_c, u_f, u_c)
        ctl[Ctl.ROWS] = n + 1
        if abs(u_c) >= sat_limit:
            sat += 1.0
            if sat > sat_max:
                end, end_tick = E_FORCE_SATURATION, n
                break
        else:
            sat = 0.0
        # SupervisedRig.step: the target's reports, the supervisor's checks, a DISARM with a trip
        tick = link[Link.TICK]
        tripped = sv.observe_target(sup_lim, sup_st, tick, status_n, link[Link.MISSED_RUN]) != sv.C_NONE
        code, u_f, u_c = sv.filter_command(sup_lim, sup_st, tick, tick, x_f_meas, x_c, True,
                                           (status_n & _LOCK_C) != 0, u_f, u_c)
        if tripped or code != sv.C_NONE:
            ctl[Ctl.SUP_TRIPS] += 1
            tripped = True
        if link[Link.INNER_ARMED] != 0 and sup_st[sv.SupState.ARMED] == 0.0:
            link[Link.PENDING] = (link[Link.PENDING] | _DISARM) & ~_ARM
            link[Link.INNER_ARMED] = 0
        # UdpRig.step: u[n] out, y[n+1] in
        flags = link[Link.PENDING]
        link[Link.PENDING] = 0
        if keep_times:
            times[0, n] = link[Link.T_RX]
        if not send_command(link, tx, hk, u_f, u_c, flags, ctx, dig):
            set_fault(link, F_SEND_REFUSED, tick, 0, 0)
            end, end_tick = E_FAULT, n
            break
        link[Link.T_TX] = monotonic_ns(ts)
        if keep_times:
            times[1, n] = link[Link.T_TX]
        armed = sup_st[sv.SupState.ARMED] != 0.0
        behind = behind_max if armed else 0
        if not await_sensor(link, rejects, flt, rx, lim_i, rx_i, rx_f, ts, tick + 1, out, n - tick, behind,
                             held_i, held_u):
            end, end_tick = E_FAULT, n
            break
        if tripped:
            end, end_tick = E_TRIP, n
            break
        skipped = link[Link.TICK] - tick - 1  # the ticks the host fell behind (never answered)
        if skipped != 0 and armed:
            if skipped < 0 or skipped > behind_max:  # a non-strict link skipped
                set_fault(link, F_SKIPPED, link[Link.TICK], tick, link[Link.TICK])
                end, end_tick = E_FAULT, n
                break
            # within UdpRig.behind_max: the target held its outputs (each tick a miss, bounded by its
            # watchdog and the supervisor's miss limit); each tick checked and recorded as it was
            ctl[Ctl.CATCH_UPS] += 1
            ctl[Ctl.HELD] += skipped
            ctl[Ctl.MOST_BEHIND] = max(ctl[Ctl.MOST_BEHIND], skipped)
            held_end, held_tick, sat = _held_rows(step, coef, cst, slots, applied, extra_slots, out,
                                                  extra_out, n, skipped, tick, r_arr, rd_arr, rdd_arr,
                                                  held_i, held_u, sup_lim, sup_st, ctl, flt, sat)
            if held_end >= 0:
                end, end_tick = held_end, held_tick
                break
        else:
            skipped = 0
        n += 1 + skipped
        if abs(flt[LinkFloat.X_F] - flt[LinkFloat.X_C]) >= stroke:
            end, end_tick = E_END_STOP, min(n, n_ticks)
            break
        ctl[Ctl.PASSED] = min(n, n_ticks)
    # every way out: the target's outputs to 0 V now (UdpRig.zero_outputs)
    if end == E_FAULT:
        sup_st[sv.SupState.ARMED] = 0.0  # the supervisor's fault(): disarmed
    link[Link.PENDING] &= ~_ARM
    link[Link.INNER_ARMED] = 0
    send_command(link, tx, hk, 0.0, 0.0, _DISARM, ctx, dig)
    ctl[Ctl.END] = end
    ctl[Ctl.END_TICK] = end_tick
    return end


_F8, _I8, _U8 = types.float64[::1], types.int64[::1], types.uint8[::1]
#: the kernel's one signature: any controller step (STEP_TYPE) runs in the same machine code
KERNEL_SIGNATURE = types.int64(STEP_TYPE, _F8, _F8, _I8, _I8, _I8, types.float64[:, ::1], _F8, _F8, _F8,
                               types.float64[:, ::1], types.float64[:, ::1], _I8, _I8, _I8, _F8, _F8, _F8,
                               _I8, _U8, _U8, _U8, types.int64[:, ::1])
_kernel = None
compile_s: float | None = None  #: how long the kernel took to compile in this process, s


def compile_kernel():
    """The compiled kernel (compiled on the first call in a process: see the module docstring)."""
    global _kernel, compile_s
    if _kernel is None:
        t0 = time.perf_counter()
        kernel = njit(nogil=True, cache=True)(_run_rig)
        flush_stale({"kernel": kernel}, "rigloop.kernel.inlined.sha256")  # cached: compiled once per install
        kernel.compile(KERNEL_SIGNATURE)
        _kernel = kernel
        fk.hmac_key(bytes(32))  # its kernel too: a session's midstates are made after the reset
        compile_s = time.perf_counter() - t0
    return _kernel


def warm_up(kernel: ControllerKernel) -> None:
    """Run the kernel once on nothing (no ticks, no socket) with ``kernel``'s step: the first call
    of a step through the loop converts it to a first-class function (numba compiles a wrapper,
    up to ~0.1 s), which must not happen between y[0] and u[0]. Its exit DISARM goes to fd -1."""
    la = LinkArrays.new(fd=-1, session=0, session_key=bytes(32), limits=UNLIMITED)
    none = np.zeros(0)
    compile_kernel()(kernel.step, kernel.coef.copy(), kernel.state.copy(), kernel.recorded_slots,
                     kernel.applied_slots, kernel.extra_slots, np.zeros((len(kernel.extra_signals), 0)),
                     none, none, none,
                     np.zeros((2, 0)), np.zeros((len(Signal), 0)), np.zeros(len(Ctl), dtype=np.int64),
                     la.link, la.rejects, la.flt, sv.limits_array_zero(), sv.new_state(), la.lim_i, la.hk,
                     la.rx, la.tx, np.zeros((2, 0), dtype=np.int64))


_memory_lock: str | None = None


def lock_memory_once() -> str:
    """hw.realtime.lock_memory, once per process (SupervisedRig.compiled_loop_refusal asks before
    the rig is reset: it takes 0.1 to 0.4 s); what it said."""
    global _memory_lock
    if _memory_lock is None:
        _memory_lock = lock_memory()
    return _memory_lock


# -- one run: the worker thread and the main thread's side ----------------------------------------
@dataclass
class RigRun:
    """What :func:`run` returns: how the kernel ended, the arrays it ran on, the scheduling granted."""

    end: RunEnd
    end_tick: int
    ticks: int  #: rows in job.out
    sup_trips: int
    scheduling: Scheduling
    ctl: np.ndarray


class _Worker(threading.Thread):
    def __init__(self, args: tuple, realtime: bool, cpu: int | None):
        super().__init__(name="dsa-mj-rigloop", daemon=True)
        self.args, self.realtime, self.cpu = args, realtime, cpu
        self.scheduling: Scheduling | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            if self.realtime:  # for this thread (SCHED_FIFO, the CPU) and the process (mlockall, once)
                self.scheduling = replace(request_realtime(0, cpu=self.cpu, lock_memory=False),
                                          mlockall=lock_memory_once())
            elif self.cpu is not None:  # the CPU alone (a lock-step target, a test)
                self.scheduling = Scheduling("not asked", "not asked", pin_cpu(self.cpu))
            try:
                compile_kernel()(*self.args)
            finally:
                if self.realtime:
                    release_realtime(0)
        except BaseException as e:  # handed to the main thread
            self.error = e


def run(job: LoopJob, kernel: ControllerKernel, la: LinkArrays, sup_lim: np.ndarray, sup_st: np.ndarray, *,
        times: np.ndarray | None = None, realtime: bool = True, cpu: int | None = None,
        why_not_realtime: str = "not asked") -> RigRun:
    """Run ``job`` in the kernel on the link ``la`` with the supervisor's arrays; the rows go into
    ``job.out`` (and blocks of ``job.chunk`` to ``job.block_recorder``, progress to
    ``job.progress``). times: int64 (2, ticks) for the CLOCK_MONOTONIC ns at which y[n] arrived and
    u[n] left (benchmarks), or None. realtime: ask for SCHED_FIFO / mlockall / ``cpu`` (without it
    ``cpu`` alone: the thread pinned); if not,
    the result's scheduling says ``why_not_realtime`` for each."""
    if times is None:
        times = np.zeros((2, 0), dtype=np.int64)
    compile_kernel()
    ctl = np.zeros(len(Ctl), dtype=np.int64)
    r_arr, rd_arr, rdd_arr = job.refs
    args = (kernel.step, kernel.coef, kernel.state, kernel.recorded_slots, kernel.applied_slots,
            kernel.extra_slots, job.controller_out, r_arr, rd_arr, rdd_arr, job.feedforward, job.out, ctl,
            la.link, la.rejects, la.flt, sup_lim, sup_st, la.lim_i, la.hk, la.rx, la.tx, times)
    worker = _Worker(args, realtime, cpu)
    rec, chunk = job.block_recorder, job.chunk
    every = job.progress_every if job.progress is not None else 0
    handed = reported = 0

    def hand_over(final: bool) -> int:
        nonlocal handed, reported
        rows = int(ctl[Ctl.ROWS])
        if rec is not None:
            while rows - handed >= chunk:
                rec.append_block(handed, job.out[:, handed:handed + chunk].T)
                handed += chunk
            if final and rows > handed:
                rec.append_block(handed, job.out[:, handed:rows].T)
                handed = rows
        if every:
            passed = int(ctl[Ctl.PASSED])
            while reported + every <= passed:
                reported += every
                job.report_progress(reported)
        return rows

    def stop_kernel(_signum: int) -> None:
        ctl[Ctl.STOP] = 1

    try:
        # SIGINT / SIGTERM held; each one sets the kernel's stop flag as it arrives; the loop's CPU
        # (``cpu``) kept free of this process's other threads
        with shielded(), on_interrupt(stop_kernel), cpu_kept_free(cpu):
            worker.start()
            while worker.is_alive():
                worker.join(POLL_S)
                if stop_requested():
                    ctl[Ctl.STOP] = 1
                hand_over(False)
            stop_requested()  # one held during the last tick: the run is whole; the caller sees it
    finally:
        if worker.is_alive():  # an error of the recorder or the progress: stop the kernel first
            ctl[Ctl.STOP] = 1
            worker.join()
    rows = hand_over(True)
    if worker.error is not None:
        raise worker.error
    scheduling = worker.scheduling or Scheduling(why_not_realtime, why_not_realtime, why_not_realtime)
    return RigRun(end=RunEnd(int(ctl[Ctl.END])), end_tick=int(ctl[Ctl.END_TICK]), ticks=rows,
                  sup_trips=int(ctl[Ctl.SUP_TRIPS]), scheduling=scheduling, ctl=ctl)


_noted: set[str] = set()


def note_once(scheduling: Scheduling) -> None:
    """Print the scheduling's one-line note (something was refused) to stderr, once per process."""
    note = scheduling.note()
    if note and note not in _noted:
        _noted.add(note)
        print(note, file=sys.stderr)


flush_stale(vars(), "rigloop.inlined.sha256")  # the cached kernels match the sources they compile in
