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

from dsa_mj import paper
from dsa_mj.trajectory.moves import TRAVEL_DISTANCE_M, tr1, tr2
from dsa_mj.trajectory.optimal import JerkLimitedTrajectory, save_move, time_optimal
from dsa_mj.units import quantity, spread
from experiments import fast_positioning as fp
from experiments.common import Check, Result, RunContext
from experiments.fastest_move import figures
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

# Targets of the study, s
TARGET_10NM_MEDIAN_S = 0.300
TARGET_10NM_EVERY_S = 0.320
TARGET_30NM_MEDIAN_S = 0.290
WALL_TIME_MAX_S = 180.0
LEARN_WALL_TIME_MAX_S = 900.0  # with --learn: 5 moves x 5 rigs x 8 trials of 2.5 s more
MOVE_FILE = "best_move.toml"
# Coarse reference shaping tried with the best limits (DesignParams: alpha 0.5, G_ffc poles 200 Hz)
SHAPING_VARIANTS = {
    "alpha 0.25": {"alpha": 0.25},
    "alpha 0.75": {"alpha": 0.75},
    "G_ffc poles 150 Hz": {"gffc_pole_hz": 150.0},
    "G_ffc poles 300 Hz": {"gffc_pole_hz": 300.0},
}
#: shaping "pays" if it lowers the objective by more than this, s: half a period of the 240 Hz
#: frame ring, by which a settling time jumps when one excursion more or less leaves the band
SHAPING_PAYS_S = 2e-3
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
                     f"margins on the tuning seeds {list(fs.TUNING_SEEDS)}, settling left to learning")
        short_budget = fs.SMOKE_BUDGET if ctx.smoke else fs.SHORTEST_BUDGET
        short = fs.shortest_moves(bench, margins, horizon, short_budget, progress=ctx.progress)
        lap("shortest_moves")
        moves = fl.learnable(found, short, plan)
        n_learn = len(moves) * len(plan.seeds) * (plan.tuning_trials + len(plan.judging_trials))
        ctx.progress(f"learn: {len(moves)} moves ({', '.join(_ms(c.move_s) for _, c in moves)} ms) x "
                     f"{len(plan.seeds)} rigs (seeds {list(plan.seeds)}) x {plan.tuning_trials} tuning + "
                     f"{len(plan.judging_trials)} judging trials of {plan.record_s:g} s")
        with ctx.progress_bar(n_learn, "runs", label="", decimals=0, plain_counts=False) as bar:
            learned = fl.learn(bench, moves, found, plan, margins, ctx.seed, ctx.progress,
                               lambda: bar.update(1))
        lap("learn")
        sim["shortest_moves"] = {
            "objective": "the move's duration, within the kinematic margins (speed, force, stroke) and "
                         "completed on every tuning seed; settling and static precision not judged",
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
    checks = _checks(ctx, sim, margins)
    notes = _notes(ctx, sim, found)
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
        "pays": bool(math.isfinite(gain) and gain > SHAPING_PAYS_S),
        "threshold_s": SHAPING_PAYS_S,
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


def _worst(s: dict | None, key: str) -> float:
    vals = s["per_seed"][key] if s else []
    return max(vals) if vals and all(math.isfinite(v) for v in vals) else math.nan


def _checks(ctx: RunContext, sim: dict, margins: fs.Margins) -> list[Check]:
    b = sim.get("best")
    med = (lambda k: b[k]) if b else (lambda k: math.nan)
    n = len(set(b["per_seed"]["seed"])) if b else len(sim["evaluation_seeds"])
    learned = "learn" in sim
    wall_max = LEARN_WALL_TIME_MAX_S if learned else WALL_TIME_MAX_S
    pp = b["per_seed"]["static_pp_m"] if b else []
    stops = b["per_seed"]["stop"] if b else ["no feasible candidate"]
    lock_lost = any(fp.lost_lock(s) for s in stops)
    v_lock = quantity(ctx.params.sensor.v_max_m_per_s, "velocity")
    checks = [
        Check(
            None,
            "best: +-10 nm positioning, median",
            TARGET_10NM_MEDIAN_S,
            med("positioning_10nm_s"),
            "s",
            f"<= {quantity(TARGET_10NM_MEDIAN_S, 'time')}",
            med("positioning_10nm_s") <= TARGET_10NM_MEDIAN_S,
        ),
        Check(
            None,
            f"best: +-10 nm positioning, every evaluation seed ({n})",
            TARGET_10NM_EVERY_S,
            _worst(b, "positioning_10nm_s"),
            "s",
            f"max <= {quantity(TARGET_10NM_EVERY_S, 'time')}",
            _worst(b, "positioning_10nm_s") <= TARGET_10NM_EVERY_S,
        ),
        Check(
            None,
            "best: +-30 nm positioning, median",
            TARGET_30NM_MEDIAN_S,
            med("positioning_30nm_s"),
            "s",
            f"<= {quantity(TARGET_30NM_MEDIAN_S, 'time')}",
            med("positioning_30nm_s") <= TARGET_30NM_MEDIAN_S,
        ),
        Check(
            None,
            "best: static r - x_f (pp), every seed",
            paper.STATIC_PP_M,
            max(pp) if pp else math.nan,
            "m",
            f"<= {quantity(margins.static_pp_m, 'error')}",
            bool(pp) and all(margins.static_ok(p) for p in pp),
        ),
        Check(
            None,
            f"best: speed of x_f, every seed (lock at {v_lock})",
            f"< {v_lock}",
            _worst(b, "max_speed_m_per_s"),
            "m/s",
            f"<= {quantity(margins.speed_m_per_s, 'velocity')} (margin)",
            _worst(b, "max_speed_m_per_s") <= margins.speed_m_per_s and not lock_lost,
            note=fp.LOCK_LOSS_NOTE if lock_lost else "",
        ),
        Check(
            None,
            "best: peak coarse force, every seed",
            f"<= {quantity(ctx.params.coarse.F_max_N, 'force')}",
            _worst(b, "max_force_N"),
            "N",
            f"<= {quantity(margins.force_N, 'force')} (margin)",
            _worst(b, "max_force_N") <= margins.force_N,
        ),
        Check(
            None,
            "best: x_f - x_c, every seed",
            f"within +-{quantity(ctx.params.fine.stroke_m, 'relative')}",
            _worst(b, "max_abs_rel_m"),
            "m",
            f"<= {quantity(margins.rel_m, 'relative')} (margin)",
            _worst(b, "max_abs_rel_m") <= margins.rel_m,
        ),
        Check(
            None,
            "best: no end-stop contact, every run completes",
            "completed",
            stops,
            "-",
            "all completed",
            all(s == "completed" for s in stops),
        ),
        Check(
            None,
            f"{ctx.name} wall time on this machine",
            wall_max,
            sim["wall_time_s"],
            "s",
            f"< {quantity(wall_max, 'time')}" + (" (with --learn)" if learned else ""),
            sim["wall_time_s"] < wall_max,
            note=f"1-min load average {sim['load_average_1min'][0]:.1f} -> {sim['load_average_1min'][1]:.1f} "
            f"on {os.cpu_count()} cores",
        ),
    ]
    if learned:
        checks.append(_learning_check(sim))
    for name in ("tr1", "tr2"):
        checks.append(
            Check(
                None,
                f"best faster into +-10 nm than {name.capitalize()} (medians)",
                "faster",
                [med("positioning_10nm_s"), sim[name]["positioning_10nm_s"]],
                "s",
                "best < Tr",
                med("positioning_10nm_s") < sim[name]["positioning_10nm_s"],
            )
        )
    return checks


def _learning_check(sim: dict) -> Check:
    """The learned best on fresh trials against the same move without a table (each rig's trial 0):
    its +-10 nm settling no longer on any rig."""
    lr = sim["learn"]
    entry = lr["candidates"][lr["best"]] if lr["best"] is not None else None
    pairs = [(max(t["settling_10nm_s"] for t in r["judging"]), r["tuning"][0]["settling_10nm_s"])
             for r in entry["rigs"]] if entry else []
    ok = bool(pairs) and all(a <= u for a, u in pairs)  # nan (not settled) compares False
    return Check(
        None,
        "learned best: +-10 nm settling on fresh trials <= without the table (trial 0), every rig",
        "no longer",
        [[a, u] for a, u in pairs],
        "s",
        "learned <= unlearned",
        ok,
        note="" if entry else "no learned move kept the margins on every rig's tuning trials",
    )


def terminal_summary(result: dict, folder) -> list[str]:
    """The lines ``dsa-mj run fastest_move`` ends with (after the checks): the best limits with their
    units, its move, positioning and settling times and its static error (medians over the evaluation
    seeds, their range beside), how many of the study's targets it meets, and where best_move.toml is
    with the command that runs it. result: result.json's content; folder: the run folder."""
    from pathlib import Path

    sim = result["sim"]
    seeds = sim["evaluation_seeds"]
    b = sim.get("best")
    targets = [c for c in result["checks"] if c["name"].startswith("best:") and c["pass"] is not None]
    met = sum(bool(c["pass"]) for c in targets)
    if not b:
        if "learn" in sim:
            return ["fastest_move --learn: no learned move kept the margins on every rig (result.json's "
                    "sim.learn); no move file written"]
        return ["fastest_move: no feasible move found (every candidate broke a limit: result.json's "
                "sim.search.rejected_by); no move file written"]

    def median(key: str, kind: str) -> str:
        vals = b["per_seed"][key]
        if not any(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return "not within the record"  # (a smoke run's records end before the move arrives)
        return spread(vals, "", kind)

    lim = b["limits"]
    move = Path(folder) / sim["move_file"] if sim.get("move_file") else None
    lines = [
        f"fastest_move: best limits v {quantity(lim['v_max_m_per_s'], 'velocity')}, a "
        f"{quantity(lim['a_max_m_per_s2'], 'acceleration')} speeding up / "
        f"{quantity(lim['a_brake_max_m_per_s2'], 'acceleration')} braking, j "
        f"{quantity(lim['j_max_m_per_s3'], 'jerk')}: a {quantity(b['move_s'], 'time')} move over "
        f"{quantity(TRAVEL_DISTANCE_M, 'position')}",
        f"  over evaluation seeds {seeds[0]}..{seeds[-1]}"
        + (f" (learned per rig, judged on fresh trials {sim['learn']['plan']['judging_trials']})"
           if b.get("learned") else "")
        + ", median (range): into +-10 nm "
        f"{median('positioning_10nm_s', 'time')}, into +-30 nm {median('positioning_30nm_s', 'time')} "
        f"from the move's start; settles into +-10 nm {median('settling_10nm_s', 'time')} after the "
        f"move's end; static error r - x_f {median('static_pp_m', 'error')} pp; peak coarse force "
        f"{median('max_force_N', 'force')}",
        f"  the study's targets: {met} of {len(targets)} met (the checks above)"
        + ("" if sim.get("tuning_seeds") is None else f"; tuning seeds {sim['tuning_seeds']}"),
    ]
    if move is not None:
        lines.append(f"  move file: {move} (run it: dsa-mj run fast_positioning --trajectory {move} "
                     "[--rig HOST:PORT --arm])")
    return lines


def _ms(x: float) -> str:
    return f"{x * 1e3:.1f}" if isinstance(x, float) and math.isfinite(x) else "-"


def table(sim: dict) -> list[str]:
    """The table of the README: paper, Tr1, Tr2, best (ms), medians with the evaluation seeds' range."""
    rows = [
        "| | +-30 nm positioning | +-10 nm positioning | +-30 nm settling | +-10 nm settling |",
        "|---|---|---|---|---|",
    ]
    keys = ("positioning_30nm_s", "positioning_10nm_s", "settling_30nm_s", "settling_10nm_s")
    for name in ("tr1", "tr2"):
        rows.append(
            f"| paper {name.capitalize()} | " + " | ".join(_ms(paper.TABLE2[name][k]) for k in keys) + " |"
        )
    for name in ("tr1", "tr2", "best"):
        s = sim.get(name)
        if s:
            cells = [f"{_ms(s[k])} ({_ms(min(s['per_seed'][k]))}-{_ms(max(s['per_seed'][k]))})" for k in keys]
            rows.append(
                f"| sim {name if name == 'best' else name.capitalize()} | " + " | ".join(cells) + " |"
            )
    return rows


def _time_note(w: dict, learned: bool = False) -> str:
    """Where the time goes, in words, from sim.where_the_time_goes (learned: said of the unlearned
    search's best beside a learned one)."""
    sm = w["shortest_move"]
    complete = sm["status"] == "feasible"

    def worst(key: str) -> float:
        return max(sm[key]) if complete else math.nan

    here = "/".join(_ms(x) for x in sm["this_rig"]["settling_10nm_s"])
    stiff = "/".join(_ms(x) for x in sm["stiff_frame"]["settling_10nm_s"])
    w_ms = {k: _ms(v) for k, v in w.items() if isinstance(v, float)}
    parts = [
        f"where the time goes{' without learning' if learned else ''}: the search's best is a move of "
        f"{w_ms['move_s']} ms + {w_ms['settling_10nm_s']} ms",
        f"settling into +-10 nm (median); the limits alone allow {w_ms['bound_speed_only_s']} ms (speed",
        f"margin) or {w_ms['bound_speed_and_force_s']} ms (speed and force margins, infinite jerk).",
        f"Faster moves pay in settling: the shortest feasible one of the search ({_ms(sm['move_s'])} ms,",
        f"j {sm['limits']['j_max_m_per_s3']:.0f} m/s^3, {worst('max_force_N'):.0f} N peak force) needs",
        f"{_ms(worst('settling_10nm_s'))} ms more into +-10 nm and {_ms(worst('settling_30nm_s'))} ms",
        f"into +-30 nm (worst tuning seed): r - x_f rings at the {w['frame_mode_hz']:.0f} Hz frame mode",
        "that the motor's reaction excites, then a slower transient of the coarse loop at the stop. On",
        f"the evaluation seeds it settles into +-10 nm in {here} ms, with the frame mode moved to",
        f"{sm['stiff_frame']['frame_mode_hz']:.0f} Hz (what-if rig) in {stiff} ms. Each 0.01 m/s of",
        f"speed margin is worth ~{w_ms['move_s_per_0p01_m_per_s']} ms of move.",
    ]
    return " ".join(parts)


def _notes(ctx: RunContext, sim: dict, found: fs.SearchResult) -> list[str]:
    seeds = sim["evaluation_seeds"]
    notes = [
        f"ms, medians over evaluation seeds {seeds[0]}..{seeds[-1]} (range); tuning seeds "
        f"{sim['tuning_seeds']}:\n" + "\n".join(table(sim))
    ]
    s = sim["search"]
    notes.append(
        f"search: {s['candidates']} candidates ({s['feasible']} feasible, {s['rejected']} rejected: "
        f"{s['rejected_by']}, {s['pruned']} pruned behind the best) in {s['wall_time_s']:.0f} s"
    )
    if "learn" in sim:
        lr = sim["learn"]
        plan = lr["plan"]
        notes.append(
            f"--learn: each move learned on rigs (seeds) {plan['seeds']} over tuning trials "
            f"{plan['tuning_trials'][0]}..{plan['tuning_trials'][-1]} (gain {lr['gain']:g}, Q from "
            f"{lr['q_cutoff_hz']:g} Hz), the best tuning trial's table judged on fresh trials "
            f"{plan['judging_trials']} of the same rig ({plan['record_s']:g} s records); ms, median "
            "(range):\n" + "\n".join(fl.table(lr))
        )
    b, w = sim.get("best"), sim.get("where_the_time_goes")
    if b is None:
        notes.append("no feasible candidate: every one broke a limit (see search.rejected_by)"
                     if "learn" not in sim else "no learned move kept the margins on every rig (sim.learn)")
        return notes
    lim = b["limits"]
    nearest = (f"nearest its margin: {w['nearest_limit']}" if not b.get("learned") else
               "learned per rig (feedforward_seedN.npz), judged on fresh trials")
    notes.append(
        f"best limits: v {lim['v_max_m_per_s']:.4f} m/s, a {lim['a_max_m_per_s2']:.2f} m/s^2 up / "
        f"{lim['a_brake_max_m_per_s2']:.2f} braking, j {lim['j_max_m_per_s3']:.0f} m/s^3; "
        f"move {b['move_s'] * 1e3:.1f} ms; {nearest}"
    )
    if not ctx.smoke:
        notes.append(_time_note(w, bool(b.get("learned"))))
        sh = sim["shaping"]
        notes.append(
            f"coarse reference shaping with the best limits (tuning seeds): best gain "
            f"{_ms(sh['best_gain_s'])} ms over the paper's alpha 0.5 / G_ffc 200 Hz: "
            + (
                "PAYS: consider DesignParams "
                + str(
                    min(
                        sh["variants"].items(),
                        key=lambda kv: (
                            kv[1]["objective_s"] if math.isfinite(kv[1]["objective_s"]) else math.inf
                        ),
                    )[0]
                )
                if sh["pays"]
                else f"does not pay (< {SHAPING_PAYS_S * 1e3:g} ms); the paper's controller is kept"
            )
        )
    else:
        notes.append(
            f"smoke mode: a {len(found.candidates)}-candidate search on records of "
            f"{fs.SMOKE_HORIZON.rest_from_s + fs.SMOKE_HORIZON.rest_s:g} s after arrival and "
            f"{sim['record_s']:g} s evaluation records (the moves do not arrive): not a result"
        )
    return notes
