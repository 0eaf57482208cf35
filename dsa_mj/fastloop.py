"""The 20 kHz loop of dsa_mj/loop.py compiled (numba), for the simulated plant and the fused controllers.

``run_loop`` uses it on its own when it can (``engine="auto"``, :func:`eligible`): the rig is an
unpatched :class:`dsa_mj.plant.Plant`, the controller an unpatched DSAController or
BenchmarkController (their fused ``coef`` / ``state`` arrays), and there is no supervisor and no
per-tick recorder. Everything else (the hardware, subclasses, custom Python controllers) runs the
Python loop. Both loops run the same
kernels (the plant's :func:`~dsa_mj.plant.plant_step`, the controllers' :func:`~dsa_mj.control.fused.step`)
in the same order with the same stop rules, so their results agree bit for bit
(tests/test_fastloop.py); this file only moves the per-tick bookkeeping out of the interpreter.

Per tick n, as the timing contract of dsa_mj/loop.py: stop if the lens touched its end stop in
the last step or the interferometer lost lock; u[n] = controller(y[n], r[n]); the row of
:data:`dsa_mj.loop.SIGNALS` for tick n; stop on a too long coarse saturation; apply u[n], y[n+1].
The compiled part returns to Python at the end of every segment (progress, recording) and when
the plant's per-block noise and floor arrays are used up (the plant refills them in Python).
"""

from __future__ import annotations

import hashlib
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
from numba import njit

from dsa_mj.control import fused
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.loop import SIGNALS
from dsa_mj.plant import S_LOCK_F, S_Q_FINE, S_X_C, S_X_F, S_Y_F, Plant, plant_step

# what a segment returns
SEGMENT_DONE, REFILL, END_STOP, LOCK_LOSS, BAD_INPUT, BAD_OUTPUT, FORCE_SATURATION = range(7)
# loop state carried across segments
L_SAT_TICKS, N_LOOP_STATE = range(2)

(R_R, R_R_C, R_X_F_MEAS, R_X_F, R_X_C, R_XHAT_C, R_E, R_REL, R_U_F, R_U_C, R_SIGMA, R_LOCK_F,
 R_SUPERVISOR_OK) = (SIGNALS.index(name) for name in (
    "r", "r_c", "x_f_meas", "x_f", "x_c", "xhat_c", "e", "rel", "u_f", "u_c", "sigma", "lock_f",
    "supervisor_ok"))


@njit(cache=True, nogil=True)  # nogil: the recorder's thread works meanwhile
def run_segment(coef, cst, ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss,
                r_arr, rd_arr, rdd_arr, out, ls, n0, n1, stroke_touch, sat_limit, sat_ticks_max):
    """Ticks n0 <= n < n1 of the closed loop; returns (code, n, u_f, u_c).

    coef, cst: the controller's coefficients and state; ip ... frictionloss: the plant's kernel
    arrays (Plant.kernel_args()); r_arr, rd_arr, rdd_arr: the reference per tick (m, m/s, m/s^2);
    out: (len(SIGNALS), ticks) rows written for every tick run; ls: loop state.
    code SEGMENT_DONE (n = n1) or REFILL (n = the next tick: the plant must refill, then sample):
    continue from n. Any other code stops the run at tick n; ticks < n are in ``out``, except for
    FORCE_SATURATION, where tick n is too (as in the Python loop). u_f, u_c: the command of the
    stopping tick, for the message of BAD_OUTPUT.
    """
    for n in range(n0, n1):
        if n > 0 and abs(st[S_Q_FINE]) >= stroke_touch:  # the last step touched the end stop
            return END_STOP, n, 0.0, 0.0
        if st[S_LOCK_F] == 0.0:
            return LOCK_LOSS, n, 0.0, 0.0
        x_f_meas = st[S_Y_F]
        r = r_arr[n]
        status, u_f, u_c = fused.step(coef, cst, x_f_meas, r, rd_arr[n], rdd_arr[n])
        if status == fused.BAD_INPUT:
            return BAD_INPUT, n, 0.0, 0.0
        if status == fused.BAD_OUTPUT:
            return BAD_OUTPUT, n, u_f, u_c
        x_f, x_c = st[S_X_F], st[S_X_C]
        out[R_R, n] = r
        out[R_R_C, n] = cst[fused.R_C]
        out[R_X_F_MEAS, n] = x_f_meas
        out[R_X_F, n] = x_f
        out[R_X_C, n] = x_c
        out[R_XHAT_C, n] = cst[fused.XC]
        out[R_E, n] = r - x_f_meas
        out[R_REL, n] = x_f - x_c
        out[R_U_F, n] = u_f
        out[R_U_C, n] = u_c
        out[R_SIGMA, n] = cst[fused.SIGMA]
        out[R_LOCK_F, n] = 1.0
        out[R_SUPERVISOR_OK, n] = 1.0
        if abs(u_c) >= sat_limit:
            ls[L_SAT_TICKS] += 1.0
            if ls[L_SAT_TICKS] > sat_ticks_max:
                return FORCE_SATURATION, n, u_f, u_c
        else:
            ls[L_SAT_TICKS] = 0.0
        if plant_step(ip, fp, st, blk, knots, qpos, qvel, ctrl, qfrc_applied, frictionloss, u_f, u_c):
            return REFILL, n + 1, u_f, u_c
    return SEGMENT_DONE, n1, 0.0, 0.0


def _flush_stale_cache() -> None:
    """Recompile ``run_segment`` when a file it inlines changed (numba checks only this file).

    numba's on-disk cache is keyed to the source of the file that defines a function; the kernels
    and slot constants that ``run_segment`` inlines live in other files. A digest of all of them
    is kept beside the cache: when it differs, the cached machine code is discarded.
    """
    here = Path(__file__).resolve().parent
    sources = [here / name for name in ("fastloop.py", "plant.py", "mjc.py", "loop.py", "control/fused.py")]
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()
    cache = getattr(run_segment, "_cache", None)
    stamp = Path(getattr(cache, "_cache_path", here / "__pycache__")) / "fastloop.inlined.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        if cache is not None:
            cache.flush()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: its sources do not change either
        pass


_flush_stale_cache()


class RecorderHandoff:
    """Hands the loop's finished ticks to a block recorder (``append_block``) in a worker thread.

    The compiled segments release the GIL, so the recorder converts and sends block k while the
    loop computes block k+1 (on a second core). One block at a time, in tick order; an error of
    the recorder is raised in the loop's thread at the next hand-over or at ``finish``.
    ``recorder`` None: does nothing.
    """

    def __init__(self, recorder, out: np.ndarray, chunk: int):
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


def eligible(rig, controller, supervisor, per_tick_recorder) -> bool:
    """Can the compiled loop run this exactly as the Python loop would?

    Only an unpatched :class:`Plant` (not a subclass; no method replaced on the class or the
    instance) and an unpatched DSAController / BenchmarkController (not a subclass; ``step`` the
    one it made, on its own coefficient and state arrays), no supervisor, no per-tick recorder.
    """
    patched = {"step", "true_positions"} & vars(rig).keys()
    plant_ok = type(rig) is Plant and Plant.is_original() and not patched
    ctrl_ok = type(controller) in (DSAController, BenchmarkController) and controller.runs_fused_step()
    return plant_ok and ctrl_ok and supervisor is None and per_tick_recorder is None


def run(plant, controller, refs, out, stroke_touch: float, sat_limit: float, sat_ticks_max: int,
        progress_every: int, max_segment: int, on_segment) -> tuple[int, int, float, float]:
    """The whole run in compiled segments; returns (code, n, u_f, u_c).

    plant: a reset Plant; controller: a reset fused controller; refs: (r, r', r'') per tick as
    contiguous float arrays; out: (len(SIGNALS), ticks). Segments are at most ``max_segment``
    ticks and end on multiples of ``progress_every`` (0: no progress). After every segment
    ``on_segment(done, progress_tick)`` is called: ``done`` ticks are final in ``out``;
    ``progress_tick`` is the tick count after which the Python loop would print a progress line
    (after the step of tick progress_tick - 1, unless it touched the end stop), else None. It
    may raise KeyboardInterrupt. Codes as :func:`run_segment`; SEGMENT_DONE at the end means completed.
    """
    r_arr, rd_arr, rdd_arr = refs
    n_ticks = r_arr.shape[0]
    ls = np.zeros(N_LOOP_STATE)
    args = plant.kernel_args()
    n = 0
    while n < n_ticks:
        n1 = min(n + max_segment, n_ticks)
        if progress_every:
            n1 = min(n1, (n // progress_every + 1) * progress_every)
        plant.ensure_sampled()
        code, n_next, u_f, u_c = run_segment(controller.coef, controller.state, *args, r_arr, rd_arr, rdd_arr,
                                             out, ls, n, n1, stroke_touch, sat_limit, sat_ticks_max)
        done = n_next + 1 if code == FORCE_SATURATION else n_next
        if code == REFILL:
            plant.refill_and_sample()
        plant.tick = n_next  # the plant stepped every tick before n_next
        plant.measurement()  # its Measurement object shows y[n_next], as after Plant.step
        due = (progress_every and n_next > n and n_next % progress_every == 0 and code != END_STOP
               and not plant.fine_at_end_stop)
        on_segment(done, n_next if due else None)
        if code not in (SEGMENT_DONE, REFILL):
            return code, n_next, u_f, u_c
        n = n_next
    if n_ticks and plant.fine_at_end_stop:  # the last step touched the end stop
        return END_STOP, n_ticks, 0.0, 0.0
    return SEGMENT_DONE, n_ticks, 0.0, 0.0
