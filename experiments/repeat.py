"""Repeated moves: what a rig does the same every move, and what it does not.

The move (Tr1, Tr2 or a move file, on fast_positioning's record) runs ``--trials`` times on the same
rig: the simulated rig keeps its identity (the friction map of its seed, the cogging, a replayed
disturbance) and draws the floor and the sensor noise afresh each trial (``Plant(trial=j)``); a lab
rig is reset and re-homed between moves by the loop, under the supervisor, armed only with
``--arm`` (each of its moves is a trial of its own). Per tick n, over the trials j,

    repeatable part  m[n] = mean_j s_j[n]          random part  sd[n] = std_j s_j[n] (ddof 1)

of s = r - x_f (measured), u_f, u_c and x_f - x_c (the evaluation interferometer's on a lab rig).
result.json keeps the rms of each part over the record and in motion, and the rms of the
trial-to-trial spread of r - x_f against the mean's: how much of the error a learned feedforward can
take away (``dsa-mj learn``). ``repeat.npz`` holds m and sd per tick (SI units). With
``--feedforward FILE`` every trial runs the learned table (the repeatable part it leaves).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dsa_mj.control.dsa import DSAController
from dsa_mj.params import ConfigError
from dsa_mj.runtime.files import atomic_write
from dsa_mj.units import quantity
from experiments import fast_positioning as fp
from experiments.common import Check, Result, RunContext
from experiments.learn import the_move
from experiments.learn_options import MoveOptions
from experiments.registry import Experiment
from experiments.repetition_figures import repeat_figure

EXPERIMENT = Experiment(
    paper="learning from repetition",
    description="one move run N times on the same rig: the repeatable part (the mean per tick) and the "
                "random part (the spread) of r - x_f, u_f, u_c and x_f - x_c",
    runs=("first",),
    study=True,
    takes_controller=True,
)

#: the signals split, as the loop records them, and their kinds for people
SIGNALS = {"e": "error", "u_f": "voltage", "u_c": "voltage", "rel": "relative"}
ARRAYS_FILE = "repeat.npz"
#: the error "repeats" if its repeatable part's rms exceeds this many times the chance level
REPEATS_FACTOR = 3.0


def repeat_options(ctx: RunContext) -> MoveOptions:
    """The repetition's options (``dsa-mj run repeat`` has none of its own: the defaults)."""
    return ctx.options if isinstance(ctx.options, MoveOptions) else MoveOptions()


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def run(ctx: RunContext) -> Result:
    opts = repeat_options(ctx)
    if opts.trials < 2:
        raise ConfigError(f"repeat: --trials must be >= 2 (a spread needs two trials), got {opts.trials}")
    t0, record = (fp.SMOKE_T0_S, fp.SMOKE_RECORD_S) if ctx.smoke else (fp.T0_S, fp.RECORD_S)
    run_name, traj = the_move(ctx, opts.move, t0)
    build = ctx.controller(DSAController)
    runs = {name: [] for name in SIGNALS}
    with ctx.recorder(t0_s=t0, record_s=record, move=traj.name, trials=opts.trials) as rec:
        for j in range(opts.trials):
            ctx.progress(f"trial {j + 1} / {opts.trials}: {traj.name}")
            res = ctx.simulate(build, traj, record, recorder=rec.run("first") if j == 0 else None,
                               run=f"trial_{j}", trial=j, feedforward=ctx.feedforward_for(run_name, traj))
            for name in SIGNALS:
                runs[name].append(res[name])
            t = res.t
    motion = (t >= traj.t0_s) & (t <= traj.t_end_s)
    parts: dict[str, dict] = {}
    arrays: dict[str, np.ndarray] = {"t_s": t}
    for name, rows in runs.items():
        a = np.vstack(rows)
        mean, spread = a.mean(axis=0), a.std(axis=0, ddof=1)
        arrays[f"{name}_mean"], arrays[f"{name}_spread"] = mean, spread
        parts[name] = {"rms_repeatable": rms(mean), "rms_random": rms(spread),
                       "rms_repeatable_motion": rms(mean[motion]), "rms_random_motion": rms(spread[motion]),
                       "max_abs_repeatable_motion": (float(np.abs(mean[motion]).max()) if motion.any()
                                                     else math.nan)}
    atomic_write(ctx.folder / ARRAYS_FILE, lambda f: np.savez(f, **arrays))
    e = parts["e"]
    sim = {"move": traj.name, "run": run_name, "trials": opts.trials, "t0_s": t0, "record_s": record,
           "parts": parts, "arrays_file": ARRAYS_FILE,
           "repeatable_share_motion": e["rms_repeatable_motion"] ** 2 / (
               e["rms_repeatable_motion"] ** 2 + e["rms_random_motion"] ** 2)}
    # The mean of N trials of pure randomness has an rms of about random / sqrt(N): a repeatable part
    # well above that is something the rig does every move (what a learned feedforward can take away).
    chance = e["rms_random_motion"] / math.sqrt(opts.trials)
    checks = [Check(None, "r - x_f in motion repeats: the repeatable part's rms / the chance level of "
                    "a mean of random trials (random rms / sqrt(trials))", "-",
                    e["rms_repeatable_motion"] / chance, "-", f"> {REPEATS_FACTOR:g}",
                    e["rms_repeatable_motion"] > REPEATS_FACTOR * chance,
                    note="how much of the error in motion a learned feedforward can take away: "
                         f"{sim['repeatable_share_motion']:.0%} of its power repeats")]
    if ctx.draws_figures:
        repeat_figure(ctx.figures / "repeat.png", t, traj, arrays, SIGNALS, opts.trials)
    return Result(sim=sim, checks=checks, notes=[summary(sim)[0]])


def summary(sim: dict) -> list[str]:
    """The parts' rms in human units, one line per signal after the headline."""
    e = sim["parts"]["e"]
    lines = [f"{sim['move']} x {sim['trials']} trials: r - x_f in motion repeats "
             f"{quantity(e['rms_repeatable_motion'], 'error')} rms, varies "
             f"{quantity(e['rms_random_motion'], 'error')} rms ({sim['repeatable_share_motion']:.0%} of its "
             "power repeats)"]
    for name, kind in SIGNALS.items():
        p = sim["parts"][name]
        lines.append(f"  {name:>3}: repeatable {quantity(p['rms_repeatable'], kind)} rms, random "
                     f"{quantity(p['rms_random'], kind)} rms over the record; in motion "
                     f"{quantity(p['rms_repeatable_motion'], kind)} / "
                     f"{quantity(p['rms_random_motion'], kind)}")
    return lines


def terminal_summary(result: dict, folder: Path) -> list[str]:
    """What ``dsa-mj repeat`` ends with: the parts and where the arrays are."""
    sim = result.get("sim") or {}
    if not sim.get("parts"):
        return []
    return [*summary(sim),
            f"per tick: {folder / sim['arrays_file']} (t_s, NAME_mean, NAME_spread; SI units)"]
