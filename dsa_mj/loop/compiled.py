"""The loop's compiled engine (numba): the simulated plant and any compiled controller, no interpreter
per tick.

Per tick n, exactly as the Python engine (dsa_mj/loop/python.py; the timing contract,
dsa_mj/rig.py): stop if the lens touched its end stop in the last step or the interferometer
lost lock; u[n] = controller(y[n], r[n]) + the feedforward's row n; the row of
:class:`~dsa_mj.loop.signals.Signal` for tick n and the controller's declared signals; stop on a
coarse force held at its limit too long;
apply u[n], y[n+1]. Both engines run the same kernels (the plant's
:func:`~dsa_mj.sim.plant.plant_step`, the controller's step of dsa_mj/control/kernel.py) in the
same order with the same stop rules and the same stop messages
(:func:`~dsa_mj.loop.signals.stop_message`), so their results agree bit for bit
(tests/test_fastloop.py); this module only moves the per-tick bookkeeping out of the interpreter.
The compiled part returns to Python at the end of every segment (progress, recording) and when
the plant's per-block noise and floor arrays are used up (the plant refills them in Python).

The controller is an argument: :func:`run_segment` takes its step as a first-class function
(:data:`~dsa_mj.control.kernel.STEP_TYPE`, an indirect call of a few ns), so the loop is compiled
and cached once for every controller, the paper's :func:`~dsa_mj.control.fused.step` and a user's
own alike (docs/compiled-controller.md).

When it runs (:func:`capability`): the rig is a :class:`~dsa_mj.sim.plant.Plant` that declares its
kernel arrays (``kernel_arrays()`` not None; a subclass that changes what the kernel does returns
None, see its docstring), the controller declares a kernel (``controller_kernel()`` not None,
:class:`~dsa_mj.control.kernel.CompiledController`; the fused controllers' subclass contract is in
:class:`~dsa_mj.control.dsa.FusedController`), there is no supervisor, and the recorder, if any,
takes whole blocks of :data:`~dsa_mj.loop.signals.SIGNALS`. The rig's type is checked by class,
not by shape: this engine runs the plant's kernel and no other, so a wrapper that forwards
``kernel_arrays`` (a hw.safety.SupervisedRig around a Plant, say) still runs on the Python engine.
"""

from __future__ import annotations

import inspect
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit, typeof, types

from dsa_mj.control.errors import non_finite_command, non_finite_input
from dsa_mj.control.kernel import STEP_TYPE, ControllerKernel, CtrlStatus, kernel_of
from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots
from dsa_mj.loop.rows import write_row
from dsa_mj.loop.signals import BlockRecorder, LoopJob, StopReason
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


def run_segment(step, coef, cst, slots, extra_slots, extra_out, st, plant, r_arr, rd_arr, rdd_arr, ff, out,
                ls, n0, n1, stroke_touch, sat_limit, sat_ticks_max):
    """Ticks n0 <= n < n1 of the closed loop; returns (SegmentEnd, n, u_f, u_c).

    step, coef, cst: the controller's kernel (dsa_mj/control/kernel.py: its step, coefficients and
    state); slots: layout :class:`dsa_mj.loop.rows.Recorded`; extra_slots: the state slots of its
    declared signals, written to extra_out (len(extra_slots), ticks); plant: the plant's arrays
    (Plant.kernel_arrays(), plant_step's arguments before u_f, u_c), st: its state array among them
    (PLANT_STATE_ARG); r_arr, rd_arr, rdd_arr: the reference per tick (m, m/s, m/s^2); ff: (2, ticks)
    the feedforward added to u_f (row 0) and u_c (row 1), V (dsa_mj/loop/feedforward.py); out:
    (len(Signal), ticks), a row written for every tick run; ls: layout LoopState.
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
        status, u_f, u_c = step(coef, cst, x_f_meas, r, rd_arr[n], rdd_arr[n])
        if status == CtrlStatus.BAD_INPUT:
            return SegmentEnd.BAD_INPUT, n, 0.0, 0.0
        if status != CtrlStatus.OK:
            return SegmentEnd.BAD_OUTPUT, n, u_f, u_c
        u_f += ff[0, n]
        u_c += ff[1, n]
        write_row(out, extra_out, n, cst, slots, extra_slots, r, x_f_meas, st[PlantState.X_F],
                  st[PlantState.X_C], u_f, u_c)
        if abs(u_c) >= sat_limit:
            ls[LoopState.SAT_TICKS] += 1.0
            if ls[LoopState.SAT_TICKS] > sat_ticks_max:
                return SegmentEnd.FORCE_SATURATION, n, u_f, u_c
        else:
            ls[LoopState.SAT_TICKS] = 0.0
        if plant_step(*plant, u_f, u_c):
            return SegmentEnd.REFILL, n + 1, u_f, u_c
    return SegmentEnd.DONE, n1, 0.0, 0.0


_F1 = types.float64[::1]
_F2 = types.float64[:, ::1]
_I1 = types.int64[::1]


def segment_signature(plant_arrays: tuple[np.ndarray, ...]):
    """run_segment's signature for a plant's kernel arrays: the controller's step a first-class
    function (STEP_TYPE), so that one compilation (and its cache) serves every controller."""
    return types.Tuple((types.int64, types.int64, types.float64, types.float64))(
        STEP_TYPE, _F1, _F1, _I1, _I1, _F2,  # step, coef, state, slots, extra_slots, extra_out
        _F1, typeof(tuple(plant_arrays)),  # st, plant
        _F1, _F1, _F1, _F2, _F2, _F1,  # r_arr, rd_arr, rdd_arr, ff, out, ls
        types.int64, types.int64, types.float64, types.float64, types.int64)  # n0, n1, limits


#: the files whose code or constants ``run_segment`` compiles in (numba's cache watches only this one);
#: the controller's step is called through a pointer, not compiled in (its own module keeps its cache)
INLINED_SOURCES = ("loop/compiled.py", "loop/rows.py", "loop/signals.py", "sim/plant.py", "sim/mjc.py",
                   "kernels/slots.py", "control/kernel.py")
# nogil: the recorder's thread works meanwhile. Compiled only for explicit signatures
# (:func:`compile_for`, which capability() calls), after the stale cache is flushed; after that, any
# other argument types are a TypeError, never a compilation specialised on one controller's step.
run_segment = njit(cache=True, nogil=True)(run_segment)
flush_if_stale([run_segment], INLINED_SOURCES, "compiled.inlined.sha256")


#: where plant_step's state array ``st`` (layout PlantState) is among its arguments, Plant.kernel_arrays()
PLANT_STATE_ARG = list(inspect.signature(plant_step.py_func).parameters).index("st")


def compile_for(plant_arrays: tuple[np.ndarray, ...]) -> None:
    """Compile (or load from the cache) run_segment for these plant arrays, once."""
    sig = segment_signature(plant_arrays)
    if sig.args not in run_segment.overloads:
        run_segment.disable_compile(False)
        try:
            run_segment.compile(sig)
        finally:
            run_segment.disable_compile()


@dataclass(frozen=True)
class Kernels:
    """What the compiled engine runs on: the plant, its kernel arrays and the controller's kernel."""

    plant: Plant
    plant_arrays: tuple[np.ndarray, ...]
    kernel: ControllerKernel


def capability(rig, controller, supervisor, tick_recorder) -> Kernels | str:
    """The kernels to run this loop compiled, or why it cannot run compiled (one clause)."""
    if not isinstance(rig, Plant):
        return f"the rig ({type(rig).__name__}) is not a dsa_mj.sim.plant.Plant"
    plant_arrays = rig.kernel_arrays()
    if plant_arrays is None:
        return f"{type(rig).__name__}.kernel_arrays() is None: it changes what the plant's kernel does"
    kernel = kernel_of(controller)
    if isinstance(kernel, str):
        return kernel
    if supervisor is not None:
        return "a supervisor filters every command in Python"
    if tick_recorder is not None:
        return "the recorder takes rows one tick at a time (no append_block with the channels of SIGNALS)"
    compile_for(plant_arrays)
    return Kernels(rig, tuple(plant_arrays), kernel)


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
    # SEGMENT_SIGNATURE takes writable arrays (a broadcast reference is a read-only view)
    r_arr, rd_arr, rdd_arr = (a if a.flags.writeable else a.copy() for a in job.refs)
    n_ticks, out = job.n_ticks, job.out
    every = job.progress_every if job.progress is not None else 0
    stroke_touch, sat_limit, sat_ticks_max = plant.stroke_touch_m, job.sat_limit_V, job.sat_ticks_max
    ls = np.zeros(len(LoopState))
    kern = k.kernel
    slots, extra_slots, extra_out = kern.recorded_slots, kern.extra_slots, job.controller_out
    plant_state = k.plant_arrays[PLANT_STATE_ARG]
    end, n, u_f, u_c = SegmentEnd.DONE, 0, 0.0, 0.0
    while n < n_ticks:
        if stop_requested():
            return None, n, u_f, u_c
        n1 = min(n + job.chunk, n_ticks)
        if every:
            n1 = min(n1, (n // every + 1) * every)
        plant.ensure_sampled()
        end, n_next, u_f, u_c = run_segment(kern.step, kern.coef, kern.state, slots, extra_slots, extra_out,
                                            plant_state, k.plant_arrays, r_arr, rd_arr, rdd_arr,
                                            job.feedforward, out, ls, n, n1, stroke_touch, sat_limit,
                                            sat_ticks_max)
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
    # the step numbers of a controller reset before tick 0 (dsa_mj/control/kernel.py): the steps
    # done before the bad input's step, and those done including the bad command's
    if end == SegmentEnd.BAD_INPUT:
        r, r_d, r_dd = (float(ref[n]) for ref in job.refs)
        error = non_finite_input(n, k.plant.measurement().x_f, r, r_d, r_dd)
        return job.stop(StopReason.NON_FINITE, n, str(error))
    if end == SegmentEnd.BAD_OUTPUT:
        return job.stop(StopReason.NON_FINITE, n, str(non_finite_command(n + 1, u_f, u_c)))
    raise AssertionError(f"unknown segment end {end!r}")
