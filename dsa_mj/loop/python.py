"""The loop's Python engine: any rig, any controller, a supervisor, any recorder.

Per tick n (the timing contract, dsa_mj/rig.py; the order of :mod:`dsa_mj.loop`): stop if the
control interferometer lost lock; u[n] = controller.step(y[n], r[n], r'[n], r''[n]) (a ValueError
stops the run: NON_FINITE), plus the feedforward's row n (dsa_mj/loop/feedforward.py); the
supervisor may clamp or zero it; the row of
:data:`~dsa_mj.loop.signals.SIGNALS` for tick n; a tripped supervisor's zero command is applied and
the run stops; stop on a coarse force held at its limit for more than the allowed ticks (the
signals the controller declares, :class:`~dsa_mj.loop.signals.ControllerSignals`, are read right
after its step and kept with the row); apply u[n]
and receive y[n+1]; stop if the fine actuator is at its end stop (the rig's flag,
:class:`dsa_mj.rig.EndStopRig`, else the measured |x_f - x_c| >= stroke); a progress line every
``progress_every`` ticks. SIGINT / SIGTERM are held while it runs and asked for before each tick
(:func:`dsa_mj.runtime.interrupts.stop_requested`): the run stops "interrupted" between two ticks,
never between a command and its record.

What the rig offers is read from its protocols (:mod:`dsa_mj.rig`), once per run: a
:class:`~dsa_mj.rig.SimulatedRig` gives the true positions for the record, an
:class:`~dsa_mj.rig.EndStopRig` the end-stop flag.
"""

from __future__ import annotations

import numpy as np

from dsa_mj.loop.signals import Controller, LoopJob, StopReason, Supervisor, TickRecorder
from dsa_mj.rig import EndStopRig, Measurement, Rig, RigStopped, SimulatedRig
from dsa_mj.runtime.interrupts import shielded, stop_requested


def run(job: LoopJob, rig: Rig, controller: Controller, y: Measurement, supervisor: Supervisor | None,
        tick_recorder: TickRecorder | None) -> tuple[StopReason, str, int]:
    """Run ``job`` from y[0] = ``y`` (rig and controller reset); returns (reason, message, ticks).

    Every tick up to the stop is in ``job.out`` and with the recorders when this returns, also
    when it raises (an unexpected error of the rig or the controller propagates).
    """
    r_list, rd_list, rdd_list = (a.tolist() for a in job.refs)  # Python floats: cheap per tick
    out, chunk, block_rec = job.out, job.chunk, job.block_recorder
    rows: list[tuple] = []  # moved into ``out`` every chunk ticks: bounded Python-object memory
    own_out, own_read = job.controller_out, job.controller_signals.read
    own_rows: list[tuple] = []  # the controller's declared signals, in step with ``rows``
    done = 0  # ticks already moved into ``out``
    append = tick_recorder.append if tick_recorder is not None else None
    true_positions = rig.true_positions if isinstance(rig, SimulatedRig) else None
    end_stop_flag = isinstance(rig, EndStopRig)
    stroke = job.limits.stroke_m
    sat_limit, sat_ticks_max = job.sat_limit_V, job.sat_ticks_max
    sat_ticks = 0
    progress, every = job.progress, job.progress_every
    reason, message = StopReason.COMPLETED, ""
    sup_filter = supervisor.filter if supervisor is not None else None
    ctrl_step = controller.step
    ff_f, ff_c = job.feedforward.tolist() if job.has_feedforward else (None, None)
    rig_step = rig.step
    stop_asked = stop_requested  # local names in the per-tick loop
    try:
        with shielded():  # SIGINT / SIGTERM held, and asked for before each tick (stop_requested)
            for n in range(job.n_ticks):
                if stop_asked():
                    reason, message = job.stop(StopReason.INTERRUPTED, n)
                    break
                if not y.lock_f:
                    reason, message = job.stop(StopReason.LOCK_LOSS, n)
                    break
                r = r_list[n]
                x_f_meas = y.x_f
                try:
                    u_f, u_c = ctrl_step(x_f_meas, r, rd_list[n], rdd_list[n])
                except ValueError as e:
                    reason, message = job.stop(StopReason.NON_FINITE, n, str(e))
                    break
                if ff_f is not None:  # the learned feedforward, beside the controller's command
                    u_f += ff_f[n]
                    u_c += ff_c[n]
                ok = 1.0
                if sup_filter is not None:
                    u_f, u_c = sup_filter(n, y, u_f, u_c)
                    if supervisor.tripped:
                        ok = 0.0
                if true_positions is not None:
                    x_f, x_c = true_positions()
                else:  # a lab rig: the two interferometers are the truth there is
                    x_f, x_c = x_f_meas, y.x_c
                rel = x_f - x_c
                # the row in the order of signals.Signal
                row = (r, controller.r_c, x_f_meas, x_f, x_c, controller.xhat_c, r - x_f_meas, rel, u_f, u_c,
                       controller.sigma, 1.0 if y.lock_f else 0.0, ok)
                if own_read is not None:  # read after the step, kept with its row
                    own_rows.append(own_read())
                rows.append(row)
                if append is not None:
                    append(n, row)
                if len(rows) == chunk:
                    block = np.array(rows)
                    rows.clear()
                    out[:, done:done + chunk] = block.T
                    if own_rows:
                        own_out[:, done:done + chunk] = np.array(own_rows, dtype=float).T
                        own_rows.clear()
                    if block_rec is not None:
                        block_rec.append_block(done, block)
                    done += chunk
                if ok == 0.0:
                    rig_step(u_f, u_c)  # the zeroed command reaches the rig
                    reason, message = job.stop(StopReason.SUPERVISOR_TRIP, n, str(supervisor.trip))
                    break
                if abs(u_c) >= sat_limit:
                    sat_ticks += 1
                    if sat_ticks > sat_ticks_max:
                        reason, message = job.stop(StopReason.FORCE_SATURATION, n)
                        break
                else:
                    sat_ticks = 0
                y = rig_step(u_f, u_c)
                if (rig.fine_at_end_stop if end_stop_flag else abs(y.x_f - y.x_c) >= stroke):
                    reason, message = job.stop(StopReason.END_STOP, n + 1)
                    break
                if progress is not None and (n + 1) % every == 0:
                    job.report_progress(n + 1)
            stop_requested()  # one held during the last tick: the run is whole; the caller sees it
    except RigStopped as e:  # the rig's own supervisor tripped (hardware mode)
        reason, message = job.stop(StopReason.SUPERVISOR_TRIP, done + len(rows), str(e))
    except KeyboardInterrupt:
        reason, message = job.stop(StopReason.INTERRUPTED, done + len(rows))
    finally:  # whatever stopped the run (an unexpected error too), keep every tick up to it
        if rows:
            block = np.array(rows)
            out[:, done:done + len(rows)] = block.T
            if own_rows:
                own_out[:, done:done + len(rows)] = np.array(own_rows, dtype=float).T
                own_rows.clear()
            if block_rec is not None:
                block_rec.append_block(done, block)
            done += len(rows)
            rows.clear()
    return reason, message, done
