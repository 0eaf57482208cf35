"""The loop's compiled engine (numba): the simulated plant and the fused controllers, no interpreter per tick.

Per tick n, exactly as the Python engine (dsa_mj/loop/python.py; the timing contract,
dsa_mj/rig.py): stop if the lens touched its end stop in the last step or the interferometer
lost lock; u[n] = controller(y[n], r[n]); the row of :class:`~dsa_mj.loop.signals.Signal` for
tick n; stop on a coarse force held at its limit too long; apply u[n], y[n+1]. Both engines run
the same kernels (the plant's :func:`~dsa_mj.sim.plant.plant_step`, the controllers'
:func:`~dsa_mj.control.fused.step`) in the same order with the same stop rules and the same stop
messages (:func:`~dsa_mj.loop.signals.stop_message`), so their results agree bit for bit
(tests/test_fastloop.py); this module only moves the per-tick bookkeeping out of the interpreter.
The compiled part returns to Python at the end of every segment (progress, recording) and when
the plant's per-block noise and floor arrays are used up (the plant refills them in Python).

When it runs (:func:`capability`): the rig is a :class:`~dsa_mj.sim.plant.Plant` and the controller
a :class:`~dsa_mj.control.dsa.FusedController` that both declare their kernel arrays
(``kernel_arrays()`` not None; a subclass that changes what the kernel does returns None, see
their docstrings), there is no supervisor, and the recorder, if any, takes whole blocks of
:data:`~dsa_mj.loop.signals.SIGNALS`. The types are checked by name, not by shape: this engine
runs those two kernels and no other, so a wrapper that forwards ``kernel_arrays`` (a
hw.safety.SupervisedRig around a Plant, say) still runs on the Python engine.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit

from dsa_mj.control import fused
from dsa_mj.control.dsa import FusedController
from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.control.fused import CtrlState, CtrlStatus
from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots
from dsa_mj.loop.signals import BlockRecorder, LoopJob, Signal, StopReason
from dsa_mj.runtime.interrupts import shielded, stop_requested
from dsa_mj.sim.plant import Plant, PlantState, plant_step


class SegmentEnd(Slots):
    """Why :func:`run_segment` returned."""

    DONE = "the segment's last tick ran: continue"
    REFILL = "the plant's per-block arrays are used up: refill, sample, continue"
    END_STOP = "the lens touched its end stop in the last step: stop"
    LOCK_LOSS = "the control interferometer lost lock: stop"
    BAD_INPUT = "a non-finite controller input: stop"
    BAD_OUTPUT = "a non-finite controller command: stop"
    FORCE_SATURATION = "the coarse force sat at its limit too long: stop"


class LoopState(Slots):
    """``ls``: the loop's state carried across segments."""

    SAT_TICKS = "consecutive ticks with |u_c| at the coarse force limit"


@njit(cache=True, nogil=True)  # nogil: the recorder's thread works meanwhile
def run_segment(coef, cst, ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss,
                r_arr, rd_arr, rdd_arr, out, ls, n0, n1, stroke_touch, sat_limit, sat_ticks_max):
    """Ticks n0 <= n < n1 of the closed loop; returns (SegmentEnd, n, u_f, u_c).

    coef, cst: the controller's kernel arrays (layouts CtrlCoef, CtrlState); ip ... frictionloss:
    the plant's (Plant.kernel_arrays()); r_arr, rd_arr, rdd_arr: the reference per tick (m, m/s,
    m/s^2); out: (len(Signal), ticks), a row written for every tick run; ls: layout LoopState.
    DONE (n = n1) or REFILL (n = the next tick: the plant must refill, then sample): continue
    from n. Any other end stops the run at tick n; ticks < n are in ``out``, except for
    FORCE_SATURATION, where tick n is too (as in the Python engine). u_f, u_c: the command of the
    stopping tick, for the message of BAD_OUTPUT.
    """
    for n in range(n0, n1):
        if n > 0 and abs(st[PlantState.Q_FINE]) >= stroke_touch:  # the last step touched the end stop
            return SegmentEnd.END_STOP, n, 0.0, 0.0
        if st[PlantState.LOCK_F] == 0.0:
            return SegmentEnd.LOCK_LOSS, n, 0.0, 0.0
        x_f_meas = st[PlantState.Y_F]
        r = r_arr[n]
        status, u_f, u_c = fused.step(coef, cst, x_f_meas, r, rd_arr[n], rdd_arr[n])
        if status == CtrlStatus.BAD_INPUT:
            return SegmentEnd.BAD_INPUT, n, 0.0, 0.0
        if status == CtrlStatus.BAD_OUTPUT:
            return SegmentEnd.BAD_OUTPUT, n, u_f, u_c
        x_f, x_c = st[PlantState.X_F], st[PlantState.X_C]
        out[Signal.r, n] = r
        out[Signal.r_c, n] = cst[CtrlState.R_C]
        out[Signal.x_f_meas, n] = x_f_meas
        out[Signal.x_f, n] = x_f
        out[Signal.x_c, n] = x_c
        out[Signal.xhat_c, n] = cst[CtrlState.KF_XC]
        out[Signal.e, n] = r - x_f_meas
        out[Signal.rel, n] = x_f - x_c
        out[Signal.u_f, n] = u_f
        out[Signal.u_c, n] = u_c
        out[Signal.sigma, n] = cst[CtrlState.SIGMA]
        out[Signal.lock_f, n] = 1.0
        out[Signal.supervisor_ok, n] = 1.0
        if abs(u_c) >= sat_limit:
            ls[LoopState.SAT_TICKS] += 1.0
            if ls[LoopState.SAT_TICKS] > sat_ticks_max:
                return SegmentEnd.FORCE_SATURATION, n, u_f, u_c
        else:
            ls[LoopState.SAT_TICKS] = 0.0
        if plant_step(ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss, u_f, u_c):
            return SegmentEnd.REFILL, n + 1, u_f, u_c
    return SegmentEnd.DONE, n1, 0.0, 0.0


#: the files whose code or constants ``run_segment`` compiles in (numba's cache watches only this one)
INLINED_SOURCES = ("loop/compiled.py", "loop/signals.py", "sim/plant.py", "sim/mjc.py", "kernels/slots.py",
                   "control/fused.py", "control/kernel.py")
flush_if_stale([run_segment], INLINED_SOURCES, "compiled.inlined.sha256")


@dataclass(frozen=True)
class Kernels:
    """What the compiled engine runs on: the plant, its kernel arrays and the controller's."""

    plant: Plant
    plant_arrays: tuple[np.ndarray, ...]
    controller: FusedController
    coef: np.ndarray
    state: np.ndarray


def capability(rig, controller, supervisor, tick_recorder) -> Kernels | str:
    """The kernels to run this loop compiled, or why it cannot run compiled (one clause)."""
    if not isinstance(rig, Plant):
        return f"the rig ({type(rig).__name__}) is not a dsa_mj.sim.plant.Plant"
    plant_arrays = rig.kernel_arrays()
    if plant_arrays is None:
        return f"{type(rig).__name__}.kernel_arrays() is None: it changes what the plant's kernel does"
    if not isinstance(controller, FusedController):
        return (f"the controller ({type(controller).__name__}) is not a fused controller "
                "(dsa_mj.control.dsa.DSAController or BenchmarkController)")
    ctrl_arrays = controller.kernel_arrays()
    if ctrl_arrays is None:
        return f"{type(controller).__name__}.kernel_arrays() is None: it changes what the fused kernel does"
    if supervisor is not None:
        return "a supervisor filters every command in Python"
    if tick_recorder is not None:
        return "the recorder takes rows one tick at a time (no append_block with the channels of SIGNALS)"
    coef, state = ctrl_arrays
    return Kernels(rig, plant_arrays, controller, coef, state)


class RecorderHandoff:
    """Hands the loop's finished ticks to a block recorder (``append_block``) in a worker thread.

    The compiled segments release the GIL, so the recorder converts and sends block k while the
    loop computes block k+1 (on a second core). One block at a time, in tick order; an error of
    the recorder is raised in the loop's thread at the next hand-over or at ``finish``.
    ``recorder`` None: does nothing.
    """

    def __init__(self, recorder: BlockRecorder | None, out: np.ndarray, chunk: int):
        self.recorder, self.out, self.chunk = recorder, out, chunk
        self.handed = 0  # ticks handed over so far
        self._pending: Future | None = None
        self._pool = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="dsa-mj-record")
                      if recorder is not None else None)

    def _hand(self, done: int) -> None:
        if self._pending is not None:
            self._pending.result()  # in order, and the recorder's error surfaces here
            self._pending = None
        a, self.handed = self.handed, done
        self._pending = self._pool.submit(self.recorder.append_block, a, self.out[:, a:done].T)

    def offer(self, done: int) -> None:
        """Ticks < ``done`` are final; hand them over once a chunk has gathered."""
        if self._pool is not None and done - self.handed >= self.chunk:
            self._hand(done)

    def finish(self, done: int) -> None:
        """Hand over the rest and wait until the recorder has every tick < ``done``."""
        if self._pool is None:
            return
        try:
            if done > self.handed:
                self._hand(done)
            if self._pending is not None:
                self._pending.result()
        finally:
            self._pool.shutdown(wait=True)


def run(job: LoopJob, k: Kernels) -> tuple[StopReason, str, int]:
    """Run ``job`` in compiled segments (plant and controller reset); returns (reason, message, ticks).

    Segments are at most ``job.chunk`` ticks and end on multiples of ``job.progress_every`` (when
    there is a progress callback), so that the progress lines are the Python engine's: after the
    step of tick m - 1 for every multiple m, unless that step touched the end stop. Every tick up
    to the stop is in ``job.out`` and with the block recorder when this returns or raises.

    SIGINT / SIGTERM are held while it runs (a handler raising inside numba's dispatcher would
    surface as a SystemError) and asked for before each segment: "interrupted" at the tick the
    next segment would have started with. One that arrives during the last segment leaves the
    run whole (its stop reason as it ended) and stays requested
    (:func:`dsa_mj.runtime.interrupts.interrupt_requested`) for the caller.
    """
    progress = _Progress()
    handoff = RecorderHandoff(job.block_recorder, job.out, job.chunk)
    try:
        with shielded():  # held here, asked for between segments (stop_requested)
            end, n, u_f, u_c = _segments(job, k, handoff, progress)
            stop_requested()  # one held during the last segment: the run is whole; the caller sees it
    except KeyboardInterrupt:  # not from a signal held here (e.g. raised by the recorder's thread)
        end = None
    finally:  # whatever stopped it, the recorder gets every tick in ``out``
        handoff.finish(progress.done)
    if end is None:
        return (*job.stop(StopReason.INTERRUPTED, progress.done), progress.done)
    return (*_stop(job, k, end, n, u_f, u_c), progress.done)


@dataclass
class _Progress:
    """``done``: the ticks final in ``job.out`` so far."""

    done: int = 0


def _segments(job: LoopJob, k: Kernels, handoff: RecorderHandoff,
              progress: _Progress) -> tuple[SegmentEnd | None, int, float, float]:
    """The segments of :func:`run`: how the last one ended (None: an interrupt stopped the run
    before the next one), its tick n and the last command (u_f, u_c)."""
    plant = k.plant
    r_arr, rd_arr, rdd_arr = job.refs
    n_ticks, out = job.n_ticks, job.out
    every = job.progress_every if job.progress is not None else 0
    stroke_touch, sat_limit, sat_ticks_max = plant.stroke_touch_m, job.sat_limit_V, job.sat_ticks_max
    ls = np.zeros(len(LoopState))
    end, n, u_f, u_c = SegmentEnd.DONE, 0, 0.0, 0.0
    while n < n_ticks:
        if stop_requested():
            return None, n, u_f, u_c
        n1 = min(n + job.chunk, n_ticks)
        if every:
            n1 = min(n1, (n // every + 1) * every)
        plant.ensure_sampled()
        end, n_next, u_f, u_c = run_segment(k.coef, k.state, *k.plant_arrays, r_arr, rd_arr, rdd_arr,
                                            out, ls, n, n1, stroke_touch, sat_limit, sat_ticks_max)
        progress.done = n_next + 1 if end == SegmentEnd.FORCE_SATURATION else n_next
        if end == SegmentEnd.REFILL:
            plant.refill_and_sample()
        plant.tick = n_next  # the plant stepped every tick before n_next
        plant.measurement()  # its Measurement object shows y[n_next], as after Plant.step
        handoff.offer(progress.done)
        if (every and n_next > n and n_next % every == 0 and end != SegmentEnd.END_STOP
                and not plant.fine_at_end_stop):
            job.report_progress(n_next)
        n = n_next
        if end not in (SegmentEnd.DONE, SegmentEnd.REFILL):
            return end, n, u_f, u_c
    # every tick ran (the last segment may have ended on a refill)
    if n_ticks and plant.fine_at_end_stop:  # the last step touched the end stop
        return SegmentEnd.END_STOP, n_ticks, u_f, u_c
    return SegmentEnd.DONE, n, u_f, u_c


def _stop(job: LoopJob, k: Kernels, end: SegmentEnd, n: int, u_f: float,
          u_c: float) -> tuple[StopReason, str]:
    """The stop reason and message of a run that ended with ``end`` at tick n."""
    if end == SegmentEnd.DONE:
        return StopReason.COMPLETED, ""
    if end == SegmentEnd.END_STOP:
        return job.stop(StopReason.END_STOP, n)
    if end == SegmentEnd.LOCK_LOSS:
        return job.stop(StopReason.LOCK_LOSS, n)
    if end == SegmentEnd.FORCE_SATURATION:
        return job.stop(StopReason.FORCE_SATURATION, n)
    if end == SegmentEnd.BAD_INPUT:
        r, r_d, r_dd = (float(ref[n]) for ref in job.refs)
        error = non_finite_input(k.controller.n, k.plant.measurement().x_f, r, r_d, r_dd)
        return job.stop(StopReason.NON_FINITE, n, str(error))
    if end == SegmentEnd.BAD_OUTPUT:
        return job.stop(StopReason.NON_FINITE, n, str(non_finite_command(k.controller.n, u_f, u_c)))
    raise AssertionError(f"unknown segment end {end!r}")
