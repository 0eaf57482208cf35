"""The one 20 kHz loop: rig + controller + trajectory (+ supervisor, recorder).

It serves the MuJoCo plant and the lab-rig driver alike (both implement dsa_mj.rig.Rig).

Timing contract
---------------
Time is the integer tick n; t = n * Ts with Ts = 1/fs, never an accumulated float.
At tick n the loop

1. takes the measurement y[n], sampled at t = n Ts (the rig returned it from the last step);
2. evaluates the reference r(n Ts) and its derivatives;
3. computes the command u[n] = controller.step(y[n], r[n], ...) (and lets the supervisor clamp
   or zero it);
4. records tick n (y[n], u[n], the controller's internal signals, the rig's ground truth at n Ts);
5. applies u[n], which the rig holds over [n Ts, (n+1) Ts), and receives y[n+1].

The loop stops cleanly, with the reason in the result, when the fine actuator reaches its end
stop, the interferometer loses lock, the coarse force stays saturated longer than a bound, the
supervisor trips, the controller rejects a non-finite input, or the user interrupts (Ctrl-C).
Every tick up to the stop is kept (arrays and recording).
"""

from __future__ import annotations

import enum
import gc
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dsa_mj.rig import COARSE_SATURATION_S, Rig, RigStopped
from dsa_mj.trajectory import Trajectory

CHUNK = 20000  #: ticks between moves of the per-tick rows into the result arrays
ENGINES = ("auto", "python", "compiled")

#: Signals kept for every tick (SI units): the recorder's default channels, in this order.
SIGNALS = ("r", "r_c", "x_f_meas", "x_f", "x_c", "xhat_c", "e", "rel", "u_f", "u_c", "sigma",
           "lock_f", "supervisor_ok")


class Controller(Protocol):
    """What the loop needs of a controller (dsa_mj.control.dsa)."""

    r_c: float
    sigma: float
    xhat_c: float

    def reset(self, x_f0: float = 0.0) -> None: ...

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]: ...


class StopReason(enum.StrEnum):
    COMPLETED = "completed"
    END_STOP = "fine actuator at its end stop"
    LOCK_LOSS = "interferometer lost lock"
    FORCE_SATURATION = "coarse force saturated too long"
    SUPERVISOR_TRIP = "safety supervisor tripped"
    NON_FINITE = "non-finite signal"
    INTERRUPTED = "interrupted"


@dataclass
class LoopResult:
    """Every tick of one run. ``signals[name]`` is an array of length ``ticks`` (SI units)."""

    reason: StopReason
    message: str
    ticks: int
    fs: float
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.reason is StopReason.COMPLETED

    @property
    def t(self) -> np.ndarray:
        """Tick times n / fs, s."""
        return np.arange(self.ticks) / self.fs

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def summary(self) -> dict[str, Any]:
        return {"reason": self.reason.value, "message": self.message, "ticks": self.ticks,
                "duration_s": self.ticks / self.fs}


@dataclass(frozen=True)
class LoopLimits:
    """When the loop stops on its own (besides the supervisor).

    saturation_s: the coarse force may sit at its limit this long (s) before the run stops.
    F_max_N: the coarse force limit, N; K_ac_N_per_V: to turn u_c into force.
    stroke_m: the fine stroke, for rigs without an end-stop flag (|x_f - x_c| measured).
    """

    F_max_N: float
    K_ac_N_per_V: float
    stroke_m: float
    saturation_s: float = COARSE_SATURATION_S

    def __post_init__(self) -> None:
        for name in ("F_max_N", "K_ac_N_per_V", "stroke_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LoopLimits.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.saturation_s >= 0:
            raise ValueError(f"LoopLimits.saturation_s must be >= 0 s, got {self.saturation_s!r}")

    @classmethod
    def from_rig(cls, rig_params, saturation_s: float = COARSE_SATURATION_S) -> LoopLimits:
        return cls(F_max_N=rig_params.coarse.F_max_N, K_ac_N_per_V=rig_params.coarse.K_ac_N_per_V,
                   stroke_m=rig_params.fine.stroke_m, saturation_s=saturation_s)


def run_loop(
    rig: Rig,
    controller: Controller,
    trajectory: Trajectory,
    duration_s: float,
    limits: LoopLimits,
    x_c0: float | None = None,
    recorder: Any = None,
    supervisor: Any = None,
    progress: Any = None,
    progress_every_s: float = 0.5,
    arm: bool = False,
    engine: str = "auto",
) -> LoopResult:
    """Run the closed loop for ``duration_s`` (s) from rest at the trajectory's start.

    rig: a Rig (the plant or the lab-rig driver). controller: see :class:`Controller`.
    trajectory: the reference r(t) with exact derivatives. x_c0: the carriage's start (default:
    the trajectory's start). recorder: a dsa_mj.record run recorder (``append(tick, row)`` in
    the order of :data:`SIGNALS`) or None. supervisor: hw.safety.Supervisor or None.
    progress: callable(str) for a line every ``progress_every_s`` of simulated time.
    arm: after the reset, arm a rig that has the notion (hw.safety.SupervisedRig: nothing moves
    unless armed); a simulated plant needs no arming.
    engine: "auto" runs the compiled loop (dsa_mj/fastloop.py, same results bit for bit, ~10x
    less overhead) when the rig is an unpatched dsa_mj.plant.Plant, the controller an unpatched
    DSAController or BenchmarkController, and there is no supervisor or per-tick recorder
    (fastloop.eligible), else this Python loop;
    "python" always this loop; "compiled" the compiled loop or a ValueError saying why not.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    fs = rig.fs
    n_ticks = round(duration_s * fs)
    t = np.arange(n_ticks) / fs  # t = n Ts from the integer tick
    r_arr, rd_arr, rdd_arr = (np.ascontiguousarray(a, dtype=float) for a in trajectory.evaluate(t))
    start = float(r_arr[0]) if x_c0 is None else x_c0

    # a recorder that takes whole blocks gets the loop's own per-CHUNK array (one conversion for
    # both); any other gets every tick
    block_rec = (recorder if recorder is not None and hasattr(recorder, "append_block")
                 and tuple(getattr(recorder, "channels", ())) == SIGNALS else None)
    append = recorder.append if recorder is not None and block_rec is None else None
    compiled = False
    if engine != "python":
        from dsa_mj import fastloop  # numba kernels: loaded on first use

        compiled = fastloop.eligible(rig, controller, supervisor, append)
        if engine == "compiled" and not compiled:
            raise ValueError("engine='compiled' needs an unpatched dsa_mj.plant.Plant and DSAController or "
                             "BenchmarkController, no supervisor, and no recorder or one with append_block "
                             "and the channels of SIGNALS")
    # the Python loop reads the reference as Python floats (cheap per-tick arithmetic)
    r_list, rd_list, rdd_list = (([], [], []) if compiled
                                 else (r_arr.tolist(), rd_arr.tolist(), rdd_arr.tolist()))
    out = np.full((len(SIGNALS), n_ticks), np.nan)
    rows: list[tuple] = []  # moved into ``out`` every CHUNK ticks: bounded Python-object memory
    done = 0  # ticks already moved into ``out``
    y = rig.reset(x_c0=start)
    if arm and hasattr(rig, "arm"):
        rig.arm()
    controller.reset(x_f0=y.x_f)
    true_positions = getattr(rig, "true_positions", None)  # simulated rigs only
    at_end_stop = getattr(type(rig), "fine_at_end_stop", None)
    sat_limit = limits.F_max_N / limits.K_ac_N_per_V
    sat_ticks_max = round(limits.saturation_s * fs)
    sat_ticks = 0
    every = max(1, round(progress_every_s * fs))
    reason, message = StopReason.COMPLETED, ""
    sup_filter = supervisor.filter if supervisor is not None else None
    ctrl_step = controller.step
    rig_step = rig.step
    gc_was_enabled = gc.isenabled()
    gc.disable()  # no collector pauses inside the 20 kHz loop
    try:
        if compiled:
            handoff = fastloop.RecorderHandoff(block_rec, out, CHUNK)

            def on_segment(b: int, progress_tick: int | None) -> None:
                nonlocal done
                done = b  # ticks in ``out``
                handoff.offer(b)
                if progress_tick is not None and progress is not None:
                    progress(f"t = {progress_tick / fs:.2f} / {duration_s:.2f} s")

            try:
                code, n, u_f, u_c = fastloop.run(
                    rig, controller, (r_arr, rd_arr, rdd_arr), out, stroke_touch=rig._stroke_touch,
                    sat_limit=sat_limit, sat_ticks_max=sat_ticks_max,
                    progress_every=every if progress is not None else 0, max_segment=CHUNK,
                    on_segment=on_segment)
            finally:  # whatever stopped it, the recorder gets every tick in ``out``
                handoff.finish(done)
            reason, message = _compiled_stop(code, n, (u_f, u_c), rig, controller,
                                             (r_arr, rd_arr, rdd_arr), limits, fs, sat_ticks_max)
        else:
            for n in range(n_ticks):
                if not y.lock_f:
                    reason, message = StopReason.LOCK_LOSS, f"control interferometer lost lock at tick {n}"
                    break
                r = r_list[n]
                x_f_meas = y.x_f
                try:
                    u_f, u_c = ctrl_step(x_f_meas, r, rd_list[n], rdd_list[n])
                except ValueError as e:
                    reason, message = StopReason.NON_FINITE, str(e)
                    break
                ok = 1.0
                if sup_filter is not None:
                    u_f, u_c = sup_filter(n, y, u_f, u_c)
                    if supervisor.tripped:
                        ok = 0.0
                if true_positions is not None:
                    x_f, x_c = true_positions()
                    rel = x_f - x_c
                else:  # a lab rig: the two interferometers are the truth there is
                    x_f, x_c = x_f_meas, y.x_c
                    rel = x_f - x_c
                row = (r, controller.r_c, x_f_meas, x_f, x_c, controller.xhat_c, r - x_f_meas, rel, u_f, u_c,
                       controller.sigma, 1.0 if y.lock_f else 0.0, ok)
                rows.append(row)
                if append is not None:
                    append(n, row)
                if len(rows) == CHUNK:
                    block = np.array(rows)
                    rows.clear()
                    out[:, done:done + CHUNK] = block.T
                    if block_rec is not None:
                        block_rec.append_block(done, block)
                    done += CHUNK
                if ok == 0.0:
                    rig_step(u_f, u_c)  # the zeroed command reaches the rig
                    reason, message = StopReason.SUPERVISOR_TRIP, str(getattr(supervisor, "trip", ""))
                    break
                if abs(u_c) >= sat_limit:
                    sat_ticks += 1
                    if sat_ticks > sat_ticks_max:
                        reason = StopReason.FORCE_SATURATION
                        held_ms = sat_ticks / fs * 1e3
                        message = f"|F_c| at {limits.F_max_N:g} N for {held_ms:.1f} ms at tick {n}"
                        break
                else:
                    sat_ticks = 0
                y = rig_step(u_f, u_c)
                if (at_end_stop.fget(rig) if at_end_stop is not None
                        else abs(y.x_f - y.x_c) >= limits.stroke_m):
                    reason, message = StopReason.END_STOP, f"fine actuator at its end stop at tick {n + 1}"
                    break
                if progress is not None and (n + 1) % every == 0:
                    progress(f"t = {(n + 1) / fs:.2f} / {duration_s:.2f} s")
    except RigStopped as e:  # the rig's own supervisor tripped (hardware mode)
        reason, message = StopReason.SUPERVISOR_TRIP, str(e)
    except KeyboardInterrupt:
        reason, message = StopReason.INTERRUPTED, f"interrupted at tick {done + len(rows)}"
    finally:  # whatever stopped the run (an unexpected error too), keep every tick up to it
        if gc_was_enabled:
            gc.enable()
        if rows:
            block = np.array(rows)
            out[:, done:done + len(rows)] = block.T
            if block_rec is not None:
                block_rec.append_block(done, block)
            done += len(rows)
            rows.clear()
    ticks = done
    if recorder is not None and reason is not StopReason.COMPLETED and hasattr(recorder, "log_event"):
        recorder.log_event(max(ticks - 1, 0), f"{reason.value}: {message}", "ERROR")
    signals = {name: out[i, :ticks] for i, name in enumerate(SIGNALS)}
    return LoopResult(reason=reason, message=message, ticks=ticks, fs=fs, signals=signals)


def _compiled_stop(code: int, n: int, u: tuple[float, float], rig: Any, controller: Any,
                   refs: tuple[np.ndarray, ...], limits: LoopLimits, fs: float,
                   sat_ticks_max: int) -> tuple[StopReason, str]:
    """The stop reason and message of the compiled loop at tick n, worded as the Python loop's."""
    from dsa_mj import fastloop
    from dsa_mj.control.dsa import _bad_input, _bad_output

    if code == fastloop.SEGMENT_DONE:
        return StopReason.COMPLETED, ""
    if code == fastloop.END_STOP:
        return StopReason.END_STOP, f"fine actuator at its end stop at tick {n}"
    if code == fastloop.LOCK_LOSS:
        return StopReason.LOCK_LOSS, f"control interferometer lost lock at tick {n}"
    if code == fastloop.FORCE_SATURATION:
        return StopReason.FORCE_SATURATION, (
            f"|F_c| at {limits.F_max_N:g} N for {(sat_ticks_max + 1) / fs * 1e3:.1f} ms at tick {n}")
    if code == fastloop.BAD_INPUT:
        r, r_d, r_dd = (float(ref[n]) for ref in refs)
        return StopReason.NON_FINITE, str(_bad_input(controller.n, rig.measurement().x_f, r, r_d, r_dd))
    if code == fastloop.BAD_OUTPUT:
        return StopReason.NON_FINITE, str(_bad_output(controller.n, *u))
    raise AssertionError(f"unknown compiled-loop code {code}")
