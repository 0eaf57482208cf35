"""Iterative learning control of one move: a feedforward on u_f and u_c learned from trial to trial.

The move (Tr1, Tr2 or a move file) runs on fast_positioning's record (2.5 s, the move from 0.5 s;
smoke: 0.3 s from 0.05 s) with the paper's controller or yours (``--controller``), ``--trials N``
times on the same rig: the simulated rig with the trial's own floor and sensor noise
(``Plant(trial=j)``: the same friction map, cogging and disturbances every trial), or a lab rig
through the driver (each move reset and re-homed by the loop, under the supervisor, armed only with
``--arm``). Before the first trial the learning filter is designed from the model (the design's
parameters: the rig's own, or ``--design-config`` for a calibrated twin; dsa_mj/learn/model.py) and
its convergence condition checked (dsa_mj/learn/ilc.py); a filter that cannot converge is refused in
one line and nothing moves. After trial j the table becomes f_{j+1} = Q (f_j - L e_j), clipped to
the amplifiers' ranges, learned from the error from the move's start on (the table may act before
it: the non-causal L anticipates). Before the move the carriage is held by static friction and does
not answer the table as the frictionless model says; learned from there too, the table's part
before the move grew trial after trial (the rms error at rest before Tr1 from 0.7 to 13 nm over 20
trials through the driver, 5 N of cogging and a lens force on the rig); cut to zero there instead,
the step at the move's start made the error in motion grow to 157 nm.

Written: ``feedforward.npz`` (the table of the best trial measured, by its error in motion;
``dsa-mj run fast_positioning --feedforward FILE`` applies it to the run it was learned for) and
result.json with ``sim.trials`` (per trial: the error in motion, its rms, the stroke used, the
table's peaks) and the learning filter's design. The recording holds the first and the last
trial. A trial whose error grows past ``DIVERGED_FACTOR`` times trial 0's rms ends the learning
(said in result.json); the best table is kept.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dsa_mj.control.dsa import DSAController
from dsa_mj.learn import ilc
from dsa_mj.learn import trials as learning
from dsa_mj.learn.model import IMPULSE_V, WINDOW_S, tail_fraction
from dsa_mj.loop.feedforward import ROW_C, ROW_F, Feedforward
from dsa_mj.params import ConfigError
from dsa_mj.trajectory.optimal import check_move_fits_rig, load_move
from dsa_mj.units import quantity
from experiments import fast_positioning as fp
from experiments.common import Check, Result, RunContext
from experiments.learn_options import MOVE_FILE_RUN, MOVE_NAMES, LearnOptions
from experiments.registry import Experiment
from experiments.repetition_figures import learn_figure

EXPERIMENT = Experiment(
    paper="learning from repetition",
    description="iterative learning control of one move: a feedforward on u_f and u_c learned trial by "
                "trial (Q-filtered norm-optimal ILC from the model's responses)",
    runs=("first", "last"),
    study=True,
    takes_controller=True,
)

#: the target: the error in motion after at most TARGET_TRIALS trials at most this share of trial 0's
TARGET_REDUCTION = 0.2
TARGET_TRIALS = 5
#: a trial whose rms error exceeds this many times trial 0's ends the learning
DIVERGED_FACTOR = 2.0
#: no growth: the last trial's rms error at most this many times the smallest of all trials
NO_GROWTH_FACTOR = 1.25
FEEDFORWARD_FILE = "feedforward.npz"


def learn_options(ctx: RunContext) -> LearnOptions:
    """The learning's options (``dsa-mj run learn`` has none of its own: the defaults)."""
    return ctx.options if isinstance(ctx.options, LearnOptions) else LearnOptions()


def the_move(ctx: RunContext, move: str, t0_s: float):
    """(run name, trajectory): tr1 / tr2, or the move of a move file (fast_positioning's "move")."""
    if move in MOVE_NAMES:
        return move, fp.TRAJECTORIES[move](t0_s=t0_s)
    path = Path(move)
    if not path.is_file():
        raise ConfigError(f"{ctx.name}: MOVE is {', '.join(MOVE_NAMES)} or a move file; "
                          f"there is no file {move}")
    try:
        traj = load_move(path, t0_s=t0_s, name="move file")
        check_move_fits_rig(traj, ctx.params)
    except (OSError, ValueError) as e:
        where = f"{ctx.name}: {move}: " if str(path) not in str(e) else f"{ctx.name}: "
        raise ConfigError(f"{where}{e}") from None
    return MOVE_FILE_RUN, traj


def run(ctx: RunContext) -> Result:
    opts = learn_options(ctx)
    if opts.trials < 1:
        raise ConfigError(f"learn: --trials must be >= 1, got {opts.trials}")
    t0, record = (fp.SMOKE_T0_S, fp.SMOKE_RECORD_S) if ctx.smoke else (fp.T0_S, fp.RECORD_S)
    run_name, traj = the_move(ctx, opts.move, t0)
    design = ctx.make_design()
    build = ctx.controller(DSAController)
    ctx.progress(f"{traj.name}: the model's response to the feedforward ({WINDOW_S * 1e3:.0f} ms after each "
                 "impulse)")
    try:
        filt, responses = learning.learning_filter(ctx.design_params, lambda: build(design), traj, record,
                                                   opts.gain, opts.q_cutoff_hz, seed=ctx.seed,
                                                   progress=ctx.progress)
    except ilc.LearningDesignError as e:
        raise ConfigError(f"learn: {e}") from None
    ctx.progress(f"learning filter: gain {filt.gain:g}, Q at {filt.q_cutoff_hz:.0f} Hz, |T| <= "
                 f"{filt.rho_max:.4f} (converges)")
    K_ac = ctx.params.coarse.K_ac_N_per_V
    trials: list[dict] = []
    tables: list[np.ndarray] = []
    errors: list[np.ndarray] = []  # r - x_f of each trial, for the figure
    ended = "completed every trial"
    with ctx.recorder(t0_s=t0, record_s=record, move=traj.name, trials=opts.trials) as rec:

        def trial(j: int, ff: Feedforward):
            ctx.progress(f"trial {j + 1} / {opts.trials}: {traj.name}")
            which = "first" if j == 0 else "last" if j == opts.trials - 1 else None
            return ctx.simulate(build, traj, record, recorder=rec.run(which) if which else None,
                                run=f"trial_{j}", trial=j, feedforward=ff)

        limits = learning.amplifier_limits(ctx.params)
        for j, f, res in learning.trials(trial, filt, opts.trials, traj, limits):
            tables.append(f)
            trials.append(trial_entry(j, res, traj, K_ac, f))
            errors.append(res["e"])
            last = trials[-1]
            ctx.progress(f"trial {j + 1}: error in motion "
                         f"{quantity(last['max_abs_error_motion_m'], 'error')}, "
                         f"rms {quantity(last['rms_error_m'], 'error')}")
            if last["rms_error_m"] > DIVERGED_FACTOR * trials[0]["rms_error_m"]:
                ended = (f"stopped after trial {j}: its rms error is more than {DIVERGED_FACTOR:g} x "
                         "trial 0's (the learning diverges on this rig: the model is too far from it)")
                break
    fs = ctx.params.fs_hz
    best = min(range(len(trials)), key=lambda j: trials[j]["max_abs_error_motion_m"])
    about = {"run": run_name, "move": traj.name, "t0_s": t0, "record_s": record, "trials": len(trials),
             "best_trial": best, "seed": ctx.seed, "rig": ctx.options.rig or "simulated"}
    table = Feedforward(fs, tables[best][ROW_F], tables[best][ROW_C], about)
    path = table.save(ctx.folder / FEEDFORWARD_FILE)
    sim = {"move": traj.name, "run": run_name, "t0_s": t0, "record_s": record, "trials": trials,
           "best_trial": best, "ended": ended, "feedforward_file": path.name,
           "filter": filt.as_dict(),
           "model": {"impulses": int(responses.h.shape[0]), "window_s": WINDOW_S,
                     "impulse_V": list(IMPULSE_V), "tail_energy_share": tail_fraction(responses)}}
    if ctx.draws_figures:
        learn_figure(ctx.figures / "learn.png", trials, res.t, traj, errors[0], errors[best], best)
    return Result(sim=sim, checks=checks(sim), notes=[summary_line(sim)])


def trial_entry(j: int, res, traj, K_ac: float, f: np.ndarray) -> dict:
    """What result.json keeps of trial j (SI units): fast_positioning's figures of the run, the
    rms error over the record and in motion, the table's peaks."""
    out = fp.evaluate(res, traj, K_ac)
    motion = (res.t >= traj.t0_s) & (res.t <= traj.t_end_s)
    e = res["e"]
    keep = ("max_abs_error_motion_m", "max_abs_rel_m", "static_pp_m", "settling_10nm_s", "settling_30nm_s",
            "max_force_N", "stop")
    entry = {"trial": j, **{k: out[k] for k in keep}}
    entry["rms_error_m"] = float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan
    entry["rms_error_motion_m"] = float(np.sqrt(np.mean(e[motion] ** 2))) if motion.any() else math.nan
    entry["u_f_ff_peak_V"], entry["u_c_ff_peak_V"] = (float(np.abs(f[k]).max()) for k in (ROW_F, ROW_C))
    return entry


def checks(sim: dict) -> list[Check]:
    """The study's targets: convergence on the model, the error in motion down to a fifth within five
    trials, no growth after."""
    t = sim["trials"]
    first = t[0]["max_abs_error_motion_m"]
    early = [x["max_abs_error_motion_m"] for x in t[1:TARGET_TRIALS + 1]]
    best_early = min(early) if early else math.nan
    rms = [x["rms_error_m"] for x in t]
    conv = sim["filter"]["convergence"]
    return [
        Check(None, "learning filter converges on the model (max |Q (1 - J L)| above 0 Hz)", "< 1",
              conv["rho_max"], "-", "< 1", conv["rho_max"] < 1.0),
        Check(None, f"error in motion within {TARGET_TRIALS} trials / trial 0's", f"<= {TARGET_REDUCTION:g}",
              best_early / first if early else math.nan, "-", f"<= {TARGET_REDUCTION:g}",
              bool(early) and best_early <= TARGET_REDUCTION * first,
              note=f"trial 0 {quantity(first, 'error')}, best of trials 1-{TARGET_TRIALS} "
                   f"{quantity(best_early, 'error')}" if early else "one trial only: nothing learned yet"),
        Check(None, "no growth: the last trial's rms error / the smallest", f"<= {NO_GROWTH_FACTOR:g}",
              rms[-1] / min(rms), "-", f"<= {NO_GROWTH_FACTOR:g}", rms[-1] <= NO_GROWTH_FACTOR * min(rms)),
    ]


def summary_line(sim: dict) -> str:
    """One line: the error in motion of trial 0 and of the best trial."""
    t = sim["trials"]
    b = t[sim["best_trial"]]
    return (f"{sim['move']}: error in motion {quantity(t[0]['max_abs_error_motion_m'], 'error')} in trial 0, "
            f"{quantity(b['max_abs_error_motion_m'], 'error')} in trial {sim['best_trial']} of {len(t)}; "
            f"{sim['ended']}")


def terminal_summary(result: dict, folder: Path) -> list[str]:
    """What ``dsa-mj learn`` ends with: the trials' errors and where the table is."""
    sim = result.get("sim") or {}
    if not sim.get("trials"):
        return []
    lines = ["trial  error in motion  rms error  u_f ff peak  u_c ff peak"]
    for x in sim["trials"]:
        cells = (quantity(x["max_abs_error_motion_m"], "error"), quantity(x["rms_error_m"], "error"),
                 quantity(x["u_f_ff_peak_V"], "voltage"), quantity(x["u_c_ff_peak_V"], "voltage"))
        lines.append(f"{x['trial']:>5}  {cells[0]:>15}  {cells[1]:>9}  {cells[2]:>11}  {cells[3]:>11}")
    lines.append(summary_line(sim))
    lines.append(f"feedforward: {folder / sim['feedforward_file']} (apply it: dsa-mj run fast_positioning "
                 f"--feedforward FILE{' --smoke' if sim['t0_s'] == fp.SMOKE_T0_S else ''})")
    return lines
