"""The one 20 kHz loop: rig + controller + trajectory (+ supervisor, recorder).

It serves the MuJoCo plant and the lab-rig driver alike (both implement dsa_mj.rig.Rig).

Per tick
--------
At tick n the loop (when y[n] is sampled and u[n] applied: the timing contract, dsa_mj/rig.py)

1. takes the measurement y[n] (the rig returned it from the last step);
2. evaluates the reference r(n Ts) and its derivatives;
3. computes the command u[n] = controller.step(y[n], r[n], ...) (and lets the supervisor clamp
   or zero it);
   and adds the learned feedforward's row n, if any (dsa_mj/loop/feedforward.py);
4. records tick n (y[n], u[n], the controller's internal signals, those it declares of its own
   (:class:`ControllerSignals`), the rig's ground truth at n Ts);
5. applies u[n] (``rig.step``) and receives y[n+1].

The loop stops cleanly, with the reason in the result, when the fine actuator reaches its end
stop, the interferometer loses lock, the coarse force stays saturated longer than a bound, the
supervisor trips, the controller rejects a non-finite input, or the user interrupts (SIGINT or
SIGTERM: "interrupted"). Every tick up to the stop is kept (arrays and recording). On every way
out, an error included, a rig the loop armed (``arm=True``, :class:`dsa_mj.rig.ArmableRig`) is
disarmed at 0 V at once, in a block no signal cuts short (:func:`dsa_mj.runtime.interrupts.shielded`).
After an interrupt no further run starts: ``run_loop`` raises
:class:`dsa_mj.runtime.interrupts.Interrupted` instead of resetting the rig.

Layout
------
``signals``: the per-tick row (:data:`SIGNALS`), stop reasons and their one message writer,
results, limits, and the protocols of controller, supervisor and recorder (no project imports).
``python``: the engine for any rig and controller. ``compiled``: the same loop in numba for the
simulated plant and any compiled controller (dsa_mj/control/kernel.py: the paper's and a user's own),
bit-identical, chosen by the capability they declare (the plant's ``kernel_arrays()``, the controller's
``controller_kernel()``; see :mod:`dsa_mj.loop.compiled`); a lab rig's own compiled loop
(:class:`dsa_mj.rig.CompiledLoopRig`, hw/rigloop.py) likewise. :func:`run_loop` sets a run up and
picks the engine.
"""

from __future__ import annotations

import gc
import math
from typing import TYPE_CHECKING

import numpy as np

from dsa_mj.loop import python
from dsa_mj.loop.interface import check_controller
from dsa_mj.loop.signals import (
    COARSE_SATURATION_S,
    SIGNALS,
    BlockRecorder,
    Controller,
    ControllerSignals,
    LoopJob,
    LoopLimits,
    LoopResult,
    ProgressBar,
    Signal,
    StopReason,
    Supervisor,
    TickRecorder,
    stop_message,
)
from dsa_mj.rig import ArmableRig, CompiledLoopRig, Rig
from dsa_mj.runtime.interrupts import check_interrupt, shielded

if TYPE_CHECKING:
    from collections.abc import Callable

    from dsa_mj.loop.feedforward import Feedforward
    from dsa_mj.trajectory.moves import Trajectory

__all__ = ["CHUNK", "COARSE_SATURATION_S", "ENGINES", "SIGNALS", "BlockRecorder", "Controller",
           "ControllerSignals", "LoopLimits", "LoopResult", "ProgressBar", "Signal", "StopReason",
           "Supervisor", "TickRecorder", "run_loop", "stop_message"]

CHUNK = 20000  #: ticks between moves of the per-tick rows into the result arrays (and recorder blocks)
ENGINES = ("auto", "python", "compiled")


def run_loop(
    rig: Rig,
    controller: Controller,
    trajectory: Trajectory,
    duration_s: float,
    limits: LoopLimits,
    x_c0: float | None = None,
    recorder: TickRecorder | BlockRecorder | None = None,
    supervisor: Supervisor | None = None,
    progress: Callable[[str], None] | ProgressBar | None = None,
    progress_every_s: float = 0.5,
    arm: bool = False,
    engine: str = "auto",
    feedforward: Feedforward | None = None,
) -> LoopResult:
    """Run the closed loop for ``duration_s`` (s) from rest at the trajectory's start.

    rig: a Rig (the plant or the lab-rig driver). controller: see :class:`Controller` (one lacking a
    member is refused before the rig is touched: dsa_mj.loop.interface.ControllerInterfaceError).
    trajectory: the reference r(t) with exact derivatives. x_c0: the carriage's start (default:
    the trajectory's start). recorder: a :class:`TickRecorder` (``append(tick, row)`` in the order
    of :data:`SIGNALS`), or a :class:`BlockRecorder` (dsa_mj.record's run: whole blocks, and the
    stop as an event), or None. supervisor: a :class:`Supervisor` (hw.safety.Supervisor) or None.
    progress: callable(str) for a line every ``progress_every_s`` of simulated time ("t = 0.50 /
    2.50 s"), or a :class:`ProgressBar` (``update_to(simulated s)``, e.g. dsa_mj.runtime.progress.Progress
    with total ``duration_s``: a bar with ETA on a terminal, the same lines on a pipe).
    arm: after the reset, arm a rig that has the notion (:class:`dsa_mj.rig.ArmableRig`, e.g.
    hw.safety.SupervisedRig: nothing moves unless armed); a simulated plant needs no arming.
    engine: "auto" runs the compiled engine (dsa_mj/loop/compiled.py, the same results bit for
    bit, ~10x less overhead) when the rig and the controller declare their kernels (a Plant and a
    controller whose ``controller_kernel()`` is not None, e.g. DSAController) and there is no
    supervisor or per-tick recorder; on a rig that runs the loop itself
    (:class:`dsa_mj.rig.CompiledLoopRig`: hw.safety.SupervisedRig around hw.driver.UdpRig,
    hw/rigloop.py) with such a controller, the same conditions, that rig's compiled loop (the same
    rows as the Python engine); else the Python engine. "python" always the Python engine;
    "compiled" a compiled one or a ValueError saying why not.
    feedforward: a learned table (:class:`dsa_mj.loop.feedforward.Feedforward`) added to the
    controller's commands at every tick by every engine (tick 0 = the record's start); None: none.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    check_controller(controller)  # a missing member in one line, before the rig is touched
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    fs = rig.fs
    n_ticks = round(duration_s * fs)
    t = np.arange(n_ticks) / fs  # t = n Ts from the integer tick
    refs = tuple(np.ascontiguousarray(a, dtype=float) for a in trajectory.evaluate(t))
    start = float(refs[0][0]) if x_c0 is None else x_c0
    # a recorder that takes whole blocks of SIGNALS gets the loop's own per-CHUNK arrays (one
    # conversion for both); any other gets every tick
    block_rec = (recorder if isinstance(recorder, BlockRecorder) and tuple(recorder.channels) == SIGNALS
                 else None)
    tick_rec = recorder if block_rec is None else None
    from dsa_mj.control.kernel import kernel_of  # numba's types: loaded on first use

    kernel = kernel_of(controller)
    declared = ControllerSignals.of(controller, None if isinstance(kernel, str) else kernel)
    kernels = None
    rig_loop = False  # the rig runs the loop itself, compiled (dsa_mj.rig.CompiledLoopRig)
    if engine != "python":
        if isinstance(rig, CompiledLoopRig):
            why = _rig_loop_refusal(rig, kernel, supervisor, tick_rec)
            rig_loop = why is None
        else:
            from dsa_mj.loop import compiled  # numba kernels: loaded on first use

            kernels = compiled.capability(rig, controller, supervisor, tick_rec)
            why = kernels if isinstance(kernels, str) else None
        if why is not None:
            if engine == "compiled":
                raise ValueError(f"engine='compiled' cannot run this loop: {why}")
            kernels = None
    job = LoopJob(fs=fs, duration_s=duration_s, refs=refs, out=np.full((len(SIGNALS), n_ticks), np.nan),
                  limits=limits, progress=progress, progress_every=max(1, round(progress_every_s * fs)),
                  chunk=CHUNK, block_recorder=block_rec, controller_signals=declared,
                  feedforward=None if feedforward is None else feedforward.table(fs, n_ticks))
    check_interrupt()  # after SIGINT / SIGTERM no run starts (dsa_mj/runtime/interrupts.py)
    y = rig.reset(x_c0=start)
    armed = arm and isinstance(rig, ArmableRig)
    gc_was_enabled = gc.isenabled()
    try:
        if armed:
            rig.arm()
        controller.reset(x_f0=y.x_f)
        declared.check_readable(type(controller).__name__)
        gc.disable()  # no collector pauses inside the 20 kHz loop
        if rig_loop:
            reason, message, ticks = rig.run_compiled(job, kernel)
        elif kernels is not None:
            reason, message, ticks = compiled.run(job, kernels)
        else:
            reason, message, ticks = python.run(job, rig, controller, y, supervisor, tick_rec)
    finally:  # every way out (stop, error, interrupt): what the loop armed is disarmed at 0 V
        if gc_was_enabled:
            gc.enable()
        if armed:
            with shielded():  # a signal must not cut this short; it is raised when it is done
                rig.disarm_now()
    if reason is not StopReason.COMPLETED and isinstance(recorder, BlockRecorder):
        recorder.log_event(max(ticks - 1, 0), f"{reason.value}: {message}", "ERROR")
    signals = {name: job.out[i, :ticks] for i, name in enumerate(SIGNALS)}
    own = {name: job.controller_out[i, :ticks] for i, name in enumerate(declared.names)}
    units = dict(zip(declared.names, declared.units, strict=True))
    return LoopResult(reason=reason, message=message, ticks=ticks, fs=fs, signals=signals,
                      controller_signals=own, controller_units=units)


def _rig_loop_refusal(rig: CompiledLoopRig, kernel: object, supervisor: Supervisor | None,
                      tick_recorder: TickRecorder | None) -> str | None:
    """Why the rig cannot run this loop compiled itself (one clause), or None (its kernel compiled).
    kernel: dsa_mj.control.kernel.kernel_of(controller) (a ControllerKernel, or why there is none)."""
    if isinstance(kernel, str):
        return kernel
    if supervisor is not None:
        return "a supervisor filters every command in Python"
    if tick_recorder is not None:
        return "the recorder takes rows one tick at a time (no append_block with the channels of SIGNALS)"
    return rig.compiled_loop_refusal(kernel)
