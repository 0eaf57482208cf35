"""Beyond Table 2: the fastest 100 mm move-and-settle the rig allows, found by search.

ruckig's time-optimal jerk-limited moves (``dsa_mj.trajectory.optimal``) are searched over their
limits (speed, acceleration speeding up and braking, jerk) to minimise the +-10 nm positioning time
(then +-30 nm) on the simulated rig with the paper's controllers (tamed PID + SMC), on fixed tuning
seeds (``experiments.fastest_move.search``: differential evolution, infeasible candidates rejected with the
binding limit). The best move is then measured, as Tr1 and Tr2, on evaluation seeds the search never
saw (``--seed N`` -> N..N+4) on fast_positioning's full records (2.5 s, move from 0.5 s, static
precision over the last second) and saved as a move file (``best_move.toml``) that
``dsa-mj run fast_positioning --trajectory FILE`` runs on the simulated rig or, with ``--rig``, on
the lab rig. Whether the coarse reference shaping (alpha, G_ffc's poles) pays is measured on the
tuning seeds with the best limits; the move file keeps the paper's controller.

With ``--learn`` (experiments/fastest_move/learned.py) the shortest moves within the kinematic
margins and the search's shortest candidates get a feedforward learned on each evaluation seed's rig
(tuning trials) and are judged on fresh trials of the same rig; ``sim.best`` is then the learned
best on those fresh trials (the search's best without a table: ``sim.best_unlearned``), the move
file holds its move and ``feedforward_seedN.npz`` each rig's table.

Figures: Fig. 14's layout for best / Tr1 / Tr2 (first evaluation seed; the search's best, unlearned)
and the Pareto fronts of positioning time against peak coarse force and against jerk.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections import Counter
from dataclasses import replace

from dsa_mj.trajectory.moves import TRAVEL_DISTANCE_M, tr1, tr2
from dsa_mj.trajectory.optimal import JerkLimitedTrajectory, save_move, time_optimal
from experiments import fast_positioning as fp
from experiments.common import Result, RunContext
from experiments.fastest_move import figures, report
from experiments.fastest_move import learned as fl
from experiments.fastest_move import search as fs
from experiments.registry import Experiment

EXPERIMENT = Experiment(
    paper="beyond Table 2",
    description="the fastest 100 mm move into +-10 nm within the rig's limits: ruckig limits searched on "
                "tuning seeds, measured with Tr1 and Tr2 on evaluation seeds",
    runs=("best", "tr1", "tr2"),
    blueprint="fig14_16",
    study=True,  # not part of `dsa-mj reproduce`: its checks feed no report row (row=None)
    takes_learn=True,
)

MOVE_FILE = "best_move.toml"
# Coarse reference shaping tried with the best limits (DesignParams: alpha 0.5, G_ffc poles 200 Hz)
SHAPING_VARIANTS = {
    "alpha 0.25": {"alpha": 0.25},
    "alpha 0.75": {"alpha": 0.75},
    "G_ffc poles 150 Hz": {"gffc_pole_hz": 150.0},
    "G_ffc poles 300 Hz": {"gffc_pole_hz": 300.0},
}
FRAME_STIFFNESS_FACTOR = 100.0  # the what-if rig: frame mode 10x higher (240 Hz -> 2.4 kHz)


def run(ctx: RunContext) -> Result:
    if ctx.options.rig:  # the search runs hundreds of candidate moves: the simulated rig only
        raise SystemExit(f"{ctx.name}: searches on the simulated rig (--config); run the best move on a "
                         "lab rig with `dsa-mj run fast_positioning --trajectory FILE --rig HOST:PORT --arm`")
    try:
        eval_seeds = fs.evaluation_seeds(ctx.seed)
    except ValueError as e:
        raise SystemExit(f"{ctx.name}: {e}") from None
    ctx.make_design()  # a rig no controller can be designed from: refused now, naming its config file
    started, load_before = time.perf_counter(), os.getloadavg()[0]
    bench = fs.Bench.of(ctx.params, ctx.design_params)
    margins = fs.Margins.from_rig(ctx.params)
    horizon, budget = (
        (fs.SMOKE_HORIZON, fs.SMOKE_BUDGET) if ctx.smoke else (fs.SEARCH_HORIZON, fs.SEARCH_BUDGET)
    )
    ctx.progress(
        f"search: differential evolution, {budget.popsize * len(fs.PARAMETERS)} members x "
        f"{budget.maxiter + 1} generations at most, tuning seeds {list(fs.TUNING_SEEDS)}"
    )
    laps: dict[str, float] = {}

    def lap(name: str) -> None:
        laps[name] = time.perf_counter() - started - sum(laps.values())

    with ctx.progress_bar(budget.maxiter + 1, "generations", label="generation", decimals=0,
                          plain_counts=False) as bar:  # on a pipe: the generation lines only
        found = fs.search(bench, margins, horizon, budget, progress=ctx.progress, on_generation=bar.update_to)
    search_s = time.perf_counter() - started
    lap("search")
    fronts = fs.complete_fronts(found, (_force, _jerk), bench, margins, horizon, progress=ctx.progress)
    lap("pareto_fronts")
    best = found.best
    shaping = _shaping(ctx, bench, best, margins, horizon) if best is not None and not ctx.smoke else None
    lap("shaping_check")

    t0, record = (fp.SMOKE_T0_S, fp.SMOKE_RECORD_S) if ctx.smoke else (fp.T0_S, fp.RECORD_S)
    trajs = {"tr1": tr1(t0_s=t0), "tr2": tr2(t0_s=t0)}
    if best is not None:
        trajs = {"best": time_optimal(0.0, TRAVEL_DISTANCE_M, best.limits, t0_s=t0, name="best"), **trajs}
    unlearned_move = best_move = trajs.get("best")
    per_seed: dict[str, list[dict]] = {name: [] for name in trajs}
    first: dict = {}
    K_ac = ctx.params.coarse.K_ac_N_per_V
    n_runs = len(eval_seeds) * len(trajs)
    with (ctx.recorder(evaluation_seed=eval_seeds[0], t0_s=t0, record_s=record) as rec,
          ctx.progress_bar(n_runs, "runs", label="", decimals=0, plain_counts=False) as bar):
        for i, seed in enumerate(eval_seeds):
            ctx.progress(
                f"evaluation seed {seed}: {', '.join(t.name for t in trajs.values())}, {record:g} s each"
            )
            for name, traj in trajs.items():
                run_rec = rec.run(name) if i == 0 else None
                res = bench.run(traj, seed, record, recorder=run_rec)
                bar.update(1)
                per_seed[name].append(fp.evaluate(res, traj, K_ac))
                if i == 0:
                    first[name] = res
                    ctx.run_status[name] = res.reason.value  # result.json's "runs": how each ended
                    psd = fp.error_psd(res)
                    if psd is not None:
                        fp.log_error_psd(run_rec, *psd)

    lap("evaluation")
    sim: dict = {name: _summary(per_seed[name], eval_seeds, trajs[name]) for name in trajs}
    sim["best"] = sim.get("best")
    unlearned = sim["best"]
    if ctx.options.learn:
        plan = fl.Plan.of(eval_seeds, ctx.smoke)
        ctx.progress("shortest moves: differential evolution for the shortest move within the kinematic "
                     "margins (the force under the motor's cap) on the tuning seeds "
                     f"{list(fs.TUNING_SEEDS)}, settling and the force margin left to learning")
        short_budget = fs.SMOKE_BUDGET if ctx.smoke else fs.SHORTEST_BUDGET
        short = fs.shortest_moves(bench, margins, horizon, short_budget, progress=ctx.progress)
        lap("shortest_moves")
        moves = fl.learnable(found, short, plan, margins.force_N)
        n_learn = len(moves) * len(plan.seeds) * (plan.tuning_trials + len(plan.judging_trials))
        durations = ", ".join(f"{c.move_s * 1e3:.1f}" for _, c in moves)
        ctx.progress(f"learn: {len(moves)} moves ({durations} ms) x "
                     f"{len(plan.seeds)} rigs (seeds {list(plan.seeds)}) x {plan.tuning_trials} tuning + "
                     f"{len(plan.judging_trials)} judging trials of {plan.record_s:g} s")
        with ctx.progress_bar(n_learn, "runs", label="", decimals=0, plain_counts=False) as bar:
            learned = fl.learn(bench, moves, found, plan, margins, ctx.seed, ctx.progress,
                               lambda: bar.update(1))
        lap("learn")
        sim["shortest_moves"] = {
            "objective": "the move's duration, within the kinematic margins (speed, stroke; the force "
                         f"<= {fs.LEARNING_FORCE_FRACTION:g} x the motor's cap) and completed on every "
                         "tuning seed; settling, static precision and the force margin judged on the "
                         "learned runs",
            "force_admitted_N": margins.before_learning(ctx.params).force_N,
            "candidates": len(short.candidates),
            "run": sum(not c.pruned for c in short.candidates),
            "kept": sum(c.feasible for c in short.candidates),
            "shortest_s": short.best.move_s if short.best is not None else math.nan,
            "message": short.message,
        }
        sim["best_unlearned"] = unlearned
        sim["best"] = None
        if learned["best"] is not None:
            entry = learned["candidates"][learned["best"]]
            move = fl.move_of(entry, plan.t0_s)
            runs, seeds, trials = fl.judged_runs(entry)
            sim["best"] = _summary(runs, seeds, move)
            sim["best"]["per_seed"]["trial"] = trials
            sim["best"]["learned"] = True
            best_move = move
        learned["feedforward_files"] = fl.save_tables(learned, ctx.folder, plan, ctx.seed)
        sim["learn"] = learned
    sim["evaluation_seeds"], sim["tuning_seeds"] = list(eval_seeds), list(fs.TUNING_SEEDS)
    sim["t0_s"], sim["record_s"] = t0, record
    sim["margins"] = margins.to_dict()
    sim["pareto"] = {
        "force": [_front_point(c) for c in fronts[0]],
        "jerk": [_front_point(c) for c in fronts[1]],
    }
    sim["shaping"] = shaping
    if best is not None:  # the search's best (unlearned): its tuning seeds' figures and where its time goes
        sim["best_tuning"] = best.to_dict()
        sim["where_the_time_goes"] = _where_the_time_goes(
            ctx, bench, unlearned, best, found, unlearned_move, margins, horizon, eval_seeds
        )
        lap("what_if")
    if sim["best"] is not None:  # the best move: the search's, or with --learn the learned best
        path = save_move(
            ctx.folder / MOVE_FILE,
            best_move,
            extra={"found": _provenance(ctx, sim)},
            comment=f"dsa-mj fastest_move (seed {ctx.seed}): the fastest 100 mm move into +-10 nm "
            "found on the simulated rig" + (" with a feedforward learned per rig (feedforward_seedN.npz)"
                                            if sim["best"].get("learned") else "")
            + ".\nRun it: dsa-mj run fast_positioning --trajectory "
            f"{MOVE_FILE} [--rig HOST:PORT --arm]",
        )
        sim["move_file"] = path.name
    sim["search"] = _search_summary(found, budget, horizon, search_s)  # after the what-if finished one
    if ctx.draws_figures:
        figures.fig14(ctx, first, trajs)
        figures.pareto(ctx, found, fronts, best)
    lap("figures")
    sim["wall_time_s"] = time.perf_counter() - started
    sim["wall_time_parts_s"] = laps
    sim["load_average_1min"] = [load_before, os.getloadavg()[0]]
    checks = report.checks(ctx, sim, margins)
    notes = report.notes(ctx, sim, found)
    return Result(sim=sim, checks=checks, notes=notes)


def _force(c: fs.Candidate) -> float:
    return c.worst("max_force_N")


def _jerk(c: fs.Candidate) -> float:
    return c.limits.j_max_m_per_s3


def _front_point(c: fs.Candidate) -> dict:
    return {
        "positioning_10nm_s": c.worst("positioning_10nm_s"),
        "positioning_30nm_s": c.worst("positioning_30nm_s"),
        "max_force_N": c.worst("max_force_N"),
        "limits": c.limits.to_dict(),
        "move_s": c.move_s,
    }


def _summary(runs: list[dict], seeds, traj) -> dict:
    """Medians over the evaluation seeds of the Table 2 keys, the per-seed values beside."""
    out: dict = {}
    for key in fs.RUN_FIGURES:
        vals = [r[key] for r in runs]
        out[key] = statistics.median(vals) if all(math.isfinite(v) for v in vals) else math.nan
    stops = [r["stop"] for r in runs]
    out["stop"] = next((s for s in stops if s != "completed"), "completed")
    out["end_stop"] = any(r["end_stop"] for r in runs)
    out["move_s"] = traj.duration_s
    out["per_seed"] = {"seed": list(seeds), **{k: [r[k] for r in runs] for k in (*fs.RUN_FIGURES, "stop")}}
    if isinstance(traj, JerkLimitedTrajectory):
        out["limits"] = traj.limits.to_dict()
    return out


def _search_summary(found: fs.SearchResult, budget: fs.Budget, horizon: fs.Horizon, wall_s: float) -> dict:
    status = Counter(c.status for c in found.candidates)
    reasons = Counter(c.rejected.split(" (seed")[0] for c in found.candidates if c.rejected)
    return {
        "optimiser": "scipy.optimize.differential_evolution (best1bin, Latin hypercube start, no polish), "
        "constraints by feasibility rules",
        "parameters": list(fs.PARAMETERS),
        "bounds": [list(b) for b in found.bounds],
        "popsize": budget.popsize,
        "maxiter": budget.maxiter,
        "rng_seed": budget.rng_seed,
        "horizon_s": {"t0": horizon.t0_s, "rest_from": horizon.rest_from_s, "rest": horizon.rest_s},
        "objective": f"worst tuning seed's +-10 nm positioning time + {fs.TIE_BREAK_30NM:g} x its +-30 nm",
        "candidates": len(found.candidates),
        "feasible": status["feasible"],
        "rejected": status["rejected"],
        "pruned": status["pruned"],
        "rejected_by": dict(reasons),
        "message": found.message,
        "wall_time_s": wall_s,
        "record": [c.to_dict() for c in found.candidates],
    }


def _shaping(ctx: RunContext, bench: fs.Bench, best: fs.Candidate, margins: fs.Margins,
             horizon: fs.Horizon) -> dict:
    """The best limits with other coarse reference shaping, on the tuning seeds (complete runs)."""
    variants = {}
    for label, change in SHAPING_VARIANTS.items():
        ctx.progress(f"shaping check: {label}")
        c = fs.evaluate_candidate(
            bench.with_design_changes(**change), best.limits, fs.TUNING_SEEDS, horizon, margins)
        variants[label] = {
            "objective_s": c.objective_s if c.feasible else math.nan,
            "status": c.status,
            "rejected": c.rejected,
            "change": change,
            "positioning_10nm_s": [r["positioning_10nm_s"] for r in c.runs],
        }
    feasible = [v["objective_s"] for v in variants.values() if math.isfinite(v["objective_s"])]
    gain = best.objective_s - min(feasible) if feasible else math.nan
    return {
        "paper_objective_s": best.objective_s,
        "variants": variants,
        "best_gain_s": gain,
        "pays": bool(math.isfinite(gain) and gain > report.SHAPING_PAYS_S),
        "threshold_s": report.SHAPING_PAYS_S,
    }


def _where_the_time_goes(
    ctx: RunContext,
    bench: fs.Bench,
    best_eval: dict,
    best: fs.Candidate,
    found: fs.SearchResult,
    traj,
    margins: fs.Margins,
    horizon: fs.Horizon,
    seeds,
) -> dict:
    """The move and the settling of the best; the bounds the limits alone set; the kinematic limit
    nearest its margin; the shortest feasible move of the search (finished on every tuning seed if
    it was pruned) and its settling, also on a what-if rig whose frame mode is out of the way
    (evaluation seeds, search records)."""
    rig = bench.params
    v = margins.speed_m_per_s
    a_net = (margins.force_N - rig.friction.max_N) / rig.coarse.m_c_kg  # speeding up against friction
    out = {
        "move_s": traj.duration_s,
        "settling_10nm_s": best_eval["settling_10nm_s"],
        "settling_30nm_s": best_eval["settling_30nm_s"],
        "bound_speed_only_s": TRAVEL_DISTANCE_M / v,
        "bound_speed_and_force_s": TRAVEL_DISTANCE_M / v + v / a_net,
        "move_s_per_0p01_m_per_s": TRAVEL_DISTANCE_M / v**2 * 0.01,  # -dT/dv of the cruise, x 0.01 m/s
        "nearest_limit": best.nearest,
        "ratios_to_margin": best.ratios,
        "frame_mode_hz": rig.frame.mode_hz,
    }
    while True:  # the shortest move not rejected, finished on every tuning seed if it was pruned
        short = min((c for c in found.candidates if not c.rejected), key=lambda c: c.move_s)
        if not short.pruned:
            break
        fs.evaluate_candidate(bench, short.limits, fs.TUNING_SEEDS, horizon, margins, resume=short)
    stiff = replace(rig, frame=replace(rig.frame, k_N_per_m=FRAME_STIFFNESS_FACTOR * rig.frame.k_N_per_m))
    fast = time_optimal(0.0, TRAVEL_DISTANCE_M, short.limits, t0_s=horizon.t0_s)

    def settle(params) -> dict:  # the shortest move on the evaluation seeds (search records)
        runs = (
            []
            if ctx.smoke
            else [
                fs.measure(
                    bench.with_params(params).run(fast, s, horizon.record_s(fast.duration_s)),
                    fast,
                    rig.coarse.K_ac_N_per_V,
                    horizon.rest_from_s,
                )
                for s in seeds
            ]
        )
        return {
            "frame_mode_hz": params.frame.mode_hz,
            "seeds": list(seeds),
            **{k: [r[k] for r in runs] for k in ("settling_10nm_s", "settling_30nm_s", "stop")},
        }

    out["shortest_move"] = {**short.to_dict(), "this_rig": settle(rig), "stiff_frame": settle(stiff)}
    return out


def _provenance(ctx: RunContext, sim: dict) -> dict:
    b = sim["best"]
    return {
        "experiment": ctx.name,
        "seed": ctx.seed,
        "smoke": ctx.smoke,
        "config": str(ctx.options.config) if ctx.options.config else "default rig",
        "tuning_seeds": sim["tuning_seeds"],
        "evaluation_seeds": sim["evaluation_seeds"],
        "positioning_10nm_s_median": b["positioning_10nm_s"],
        "positioning_30nm_s_median": b["positioning_30nm_s"],
        "max_force_N_median": b["max_force_N"],
        "learned": bool(b.get("learned")),
        **({"feedforward_files": sim["learn"]["feedforward_files"]} if b.get("learned") else {}),
    }


#: the closing lines of ``dsa-mj run fastest_move`` (experiments/run.py looks for them here)
terminal_summary = report.terminal_summary
