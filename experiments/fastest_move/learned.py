"""``fastest_move --learn``: the search's shortest moves with a learned feedforward, learned on each
rig and judged on fresh trials of the same rig.

What repeats from move to move is what iterative learning control removes (dsa_mj/learn): after a
fast stop r - x_f rings at the 240 Hz frame mode and follows the Kalman filter's error on x_c, the
same every move, so the shortest feasible moves of the search lose 20-30 ms settling into +-10 nm
that a table on u_f and u_c can take away. Here:

* the moves: the :data:`SHORTEST` shortest moves that keep the kinematic margins (speed, stroke;
  the force below the motor's cap, search.Margins.before_learning) and complete on every tuning
  seed without a table, however long they then take to settle (search.shortest_moves: the search's
  own optimum trades move time for settling, which learning takes away, and the table lowers the
  peak force too); the :data:`SHORTEST_WITHIN_FORCE_MARGIN` shortest of them that kept the force
  margin without a table as well (in case the table cannot bring the others within it); the
  :data:`CANDIDATES` shortest candidates of the search that no kinematic limit rejected and whose
  runs did not stop (feasible, pruned behind the best, or rejected on the static
  precision or the settling of the search's short records only: what learning may change); and the
  search's best;
* the rigs: the evaluation seeds (``--seed N``: N..N+4), which the search never saw;
* per move: the learning filter designed from the model (dsa_mj/learn/trials.py, the defaults of
  ``dsa-mj learn``); per move and rig: :data:`TUNING_TRIALS` tuning trials (trial 0 without a table,
  the table learned from the move's start on, the stop and the settling included); of them the best
  trial within the margins (by the search's objective; of equals the latest) gives the rig's table;
  that table is judged on the fresh trials :data:`JUDGING_TRIALS` of the same rig (new floor and
  sensor noise) with fast_positioning's figures on its full records and the search's margins
  (speed, force, stroke, static precision);
* the learned best: the move whose tuning trials give the lowest objective (the worst rig's),
  within the margins on every rig; ``sim.best`` holds its judging trials, one entry per rig and
  trial. The judging trials choose nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsa_mj.learn import ilc
from dsa_mj.learn import trials as learning
from dsa_mj.loop.feedforward import ROW_C, ROW_F, Feedforward
from dsa_mj.trajectory.moves import TRAVEL_DISTANCE_M
from dsa_mj.trajectory.optimal import JerkLimits, time_optimal
from experiments import fast_positioning as fp
from experiments.fastest_move import search as fs
from experiments.learn_options import DEFAULT_GAIN, DEFAULT_Q_CUTOFF_HZ, MOVE_FILE_RUN

#: the moves learned: the shortest of the kinematic search (search.shortest_moves), the shortest
#: learnable candidates of the search (beside its unlearned best)
SHORTEST = 3
SHORTEST_WITHIN_FORCE_MARGIN = 1
CANDIDATES = 2
TUNING_TRIALS = 10
JUDGING_TRIALS = (100, 101)
#: what a search rejection may be for a move to be learned: limits learning may change (the others,
#: speed, force, stroke and a stopped run, exclude it)
LEARNABLE_REJECTIONS = ("static", "not settled")
#: the smoke run: fewer moves, rigs and trials, on records the 100 mm moves arrive in with
#: fast_positioning's second at rest after them (s)
SMOKE_SHORTEST = 1
SMOKE_SHORTEST_WITHIN_FORCE_MARGIN = 0
SMOKE_CANDIDATES = 1
SMOKE_SEEDS = 2
SMOKE_TUNING_TRIALS = 3
SMOKE_JUDGING_TRIALS = (100,)
SMOKE_RECORD_S = 1.5
#: the tables written, one per rig: FEEDFORWARD_FILE.format(seed=N)
FEEDFORWARD_FILE = "feedforward_seed{seed}.npz"
#: the figures each trial keeps (fast_positioning's, SI units)
TRIAL_FIGURES = (*fs.RUN_FIGURES, "max_abs_error_motion_m", "stop", "end_stop")


@dataclass(frozen=True)
class Plan:
    """How much is learned: the record (s), the rigs (seeds), the trials, how many moves of each
    source (:func:`learnable`)."""

    t0_s: float
    record_s: float
    seeds: tuple[int, ...]
    tuning_trials: int
    judging_trials: tuple[int, ...]
    shortest: int
    shortest_within_force_margin: int
    candidates: int

    @classmethod
    def of(cls, eval_seeds: tuple[int, ...], smoke: bool) -> Plan:
        if smoke:
            return cls(fp.SMOKE_T0_S, SMOKE_RECORD_S, eval_seeds[:SMOKE_SEEDS], SMOKE_TUNING_TRIALS,
                       SMOKE_JUDGING_TRIALS, SMOKE_SHORTEST, SMOKE_SHORTEST_WITHIN_FORCE_MARGIN,
                       SMOKE_CANDIDATES)
        return cls(fp.T0_S, fp.RECORD_S, eval_seeds, TUNING_TRIALS, JUDGING_TRIALS, SHORTEST,
                   SHORTEST_WITHIN_FORCE_MARGIN, CANDIDATES)

    def to_dict(self) -> dict:
        return {"t0_s": self.t0_s, "record_s": self.record_s, "seeds": list(self.seeds),
                "tuning_trials": list(range(self.tuning_trials)), "judging_trials": list(self.judging_trials),
                "shortest": self.shortest, "shortest_within_force_margin": self.shortest_within_force_margin,
                "candidates": self.candidates}


def learnable(found: fs.SearchResult, short: fs.SearchResult | None, plan: Plan,
              force_margin_N: float) -> list[tuple[str, fs.Candidate]]:
    """The moves learned, shortest first, each with where it comes from: the ``plan.shortest``
    shortest of :func:`~experiments.fastest_move.search.shortest_moves` (``short``: the kinematic
    margins kept on every tuning seed without a table, the force below the motor's cap, the settling
    left to the learning), the ``plan.shortest_within_force_margin`` shortest of them whose peak force
    kept ``force_margin_N`` (N) too, the ``plan.candidates`` shortest moves of the search no kinematic
    limit rejected (:data:`LEARNABLE_REJECTIONS`) no longer than its best, and the search's best
    (unlearned)."""
    best = found.best
    ok = [c for c in found.candidates if not c.rejected or c.rejected.startswith(LEARNABLE_REJECTIONS)]
    if best is not None:
        ok = [c for c in ok if c.move_s <= best.move_s]
    kept = [c for c in short.candidates if c.feasible] if short is not None else []
    kept.sort(key=lambda c: c.move_s)
    within = [c for c in kept if c.worst("max_force_N") <= force_margin_N]
    picks = [("shortest moves", c) for c in kept[:plan.shortest]]
    picks += [("shortest moves, force margin kept", c) for c in within[:plan.shortest_within_force_margin]]
    picks += [("search", c) for c in sorted(ok, key=lambda c: c.move_s)[:plan.candidates]]
    if best is not None:
        picks.append(("search's best", best))
    out: dict[tuple, tuple[str, fs.Candidate]] = {}
    for source, c in picks:
        key = tuple(c.limits.to_dict().values())
        out[key] = (source, c) if key not in out or source == "search's best" else out[key]
    return sorted(out.values(), key=lambda sc: sc[1].move_s)


def objective(run: dict) -> float:
    """The search's objective of one run: +-10 nm positioning + TIE_BREAK_30NM x +-30 nm (s); inf
    if it does not settle."""
    v = run["positioning_10nm_s"] + fs.TIE_BREAK_30NM * run["positioning_30nm_s"]
    return v if math.isfinite(v) else math.inf


def _entry(j: int, res, traj, K_ac: float, margins: fs.Margins, f: np.ndarray | None) -> dict:
    out = fp.evaluate(res, traj, K_ac)
    entry = {"trial": j, **{k: out[k] for k in TRIAL_FIGURES}}
    entry["violates"] = fs.judge(out, margins)[0]
    entry["objective_s"] = objective(out)
    peaks = (0.0, 0.0) if f is None else (float(np.abs(f[ROW_F]).max()), float(np.abs(f[ROW_C]).max()))
    entry["u_f_ff_peak_V"], entry["u_c_ff_peak_V"] = peaks
    return entry


def learn_on_rig(bench: fs.Bench, traj, filt: ilc.LearningFilter, seed: int, plan: Plan,
                 margins: fs.Margins, say: Callable[[str], None], tick: Callable[[], None]
                 ) -> tuple[dict, np.ndarray]:
    """One move on one rig: the tuning trials, the rig's table (the best tuning trial within the
    margins; trial 0's empty table if none), its judging trials. Returns (what result.json keeps,
    the table (2, ticks) V)."""
    K_ac = bench.params.coarse.K_ac_N_per_V
    limits = learning.amplifier_limits(bench.params)
    tuning: list[dict] = []
    tables: list[np.ndarray] = []

    def run(j: int, ff: Feedforward):
        res = bench.run(traj, seed, plan.record_s, trial=j, feedforward=ff)
        tick()
        return res

    for j, f, res in learning.trials(run, filt, plan.tuning_trials, traj, limits):
        tables.append(f)
        tuning.append(_entry(j, res, traj, K_ac, margins, f))
        t = tuning[-1]
        say(f"seed {seed}, tuning trial {j}: into +-10 nm {_ms(t['positioning_10nm_s'])} ms, +-30 nm "
            f"{_ms(t['positioning_30nm_s'])} ms" + (f" ({t['violates']})" if t["violates"] else ""))
        if not res.completed:
            break  # nothing to learn from a run that stopped
    within = [t for t in tuning if not t["violates"]]
    # the lowest objective; of equals the latest trial (its table learned from the most trials)
    chosen = min(within, key=lambda t: (t["objective_s"], -t["trial"]))["trial"] if within else 0
    table = tables[chosen]
    ff = Feedforward(filt.fs_hz, table[ROW_F], table[ROW_C])
    judging = []
    for j in plan.judging_trials:
        res = bench.run(traj, seed, plan.record_s, trial=j, feedforward=ff)
        tick()
        judging.append(_entry(j, res, traj, K_ac, margins, table))
        t = judging[-1]
        say(f"seed {seed}, judging trial {j} (table of trial {chosen}): into +-10 nm "
            f"{_ms(t['positioning_10nm_s'])} ms, +-30 nm {_ms(t['positioning_30nm_s'])} ms"
            + (f" ({t['violates']})" if t["violates"] else ""))
    return {"seed": seed, "chosen_trial": chosen, "tuning": tuning, "judging": judging}, table


def learn(bench: fs.Bench, moves: list[tuple[str, fs.Candidate]], found: fs.SearchResult, plan: Plan,
          margins: fs.Margins, seed: int, progress: Callable[[str], None], tick: Callable[[], None]) -> dict:
    """Every move of ``moves`` (:func:`learnable`) on every rig of ``plan``; ``seed`` draws the model's
    impulses. Returns sim.learn (SI units): per move its filter and per rig its trials; ``best``: the
    index of the learned best (None if no move kept the margins on every rig's tuning trials)."""
    out: dict = {"plan": plan.to_dict(), "fs_hz": bench.params.fs_hz, "gain": DEFAULT_GAIN,
                 "q_cutoff_hz": DEFAULT_Q_CUTOFF_HZ, "lead_s": learning.LEAD_S,
                 "candidates": [], "best": None}
    tables: dict[int, dict[int, np.ndarray]] = {}
    for i, (source, c) in enumerate(moves):
        traj = time_optimal(0.0, TRAVEL_DISTANCE_M, c.limits, t0_s=plan.t0_s, name="best")
        head = f"learn: move {i + 1}/{len(moves)} ({_ms(traj.duration_s)} ms)"
        progress(f"{head}: the model's response to the feedforward")
        entry = {"limits": c.limits.to_dict(), "move_s": traj.duration_s, "from": source,
                 "search_status": c.status,
                 "search_rejected": c.rejected, "unlearned_best": c is found.best, "rigs": []}
        out["candidates"].append(entry)
        try:
            filt, _ = learning.learning_filter(bench.design_params, bench.controller, traj, plan.record_s,
                                               DEFAULT_GAIN, DEFAULT_Q_CUTOFF_HZ, seed=seed)
        except ilc.LearningDesignError as e:
            entry["rejected"] = f"no learning filter: {e}"
            progress(f"{head}: {entry['rejected']}")
            continue
        entry["filter"] = {"q_cutoff_hz": filt.q_cutoff_hz, "rho_max": filt.rho_max}
        tables[i] = {}
        for s in plan.seeds:
            rig, tables[i][s] = learn_on_rig(bench, traj, filt, s, plan, margins,
                                             lambda m, head=head: progress(f"{head}, {m}"), tick)
            entry["rigs"].append(rig)
        chosen = [r["tuning"][r["chosen_trial"]] for r in entry["rigs"]]
        broken = [f"{t['violates']} (seed {r['seed']})" for r, t in zip(entry["rigs"], chosen, strict=True)
                  if t["violates"]]
        entry["rejected"] = "; ".join(broken)
        entry["objective_s"] = max(t["objective_s"] for t in chosen) if not broken else math.inf
    ranked = [i for i, e in enumerate(out["candidates"])
              if not e["rejected"] and math.isfinite(e["objective_s"])]
    if ranked:
        out["best"] = min(ranked, key=lambda i: (out["candidates"][i]["objective_s"], i))
    out["tables"] = tables  # taken out before result.json (save_tables)
    return out


def move_of(entry: dict, t0_s: float):
    """The move of a learned candidate (sim.learn.candidates[i]), starting at ``t0_s``."""
    return time_optimal(0.0, TRAVEL_DISTANCE_M, JerkLimits(**entry["limits"]), t0_s=t0_s, name="best")


def judged_runs(entry: dict) -> tuple[list[dict], list[int], list[int]]:
    """(the judging trials' figures, their seeds, their trials) of a learned move, rig by rig."""
    runs = [t for r in entry["rigs"] for t in r["judging"]]
    return runs, [r["seed"] for r in entry["rigs"] for _ in r["judging"]], [t["trial"] for t in runs]


def save_tables(learned: dict, folder: Path, plan: Plan, ctx_seed: int) -> list[str]:
    """The learned best's table of each rig (``fast_positioning --trajectory best_move.toml --seed N
    --feedforward FILE`` applies it, on that rig's trial 0); removes the tables from ``learned``."""
    tables = learned.pop("tables")
    if learned["best"] is None:
        return []
    entry = learned["candidates"][learned["best"]]
    names = []
    for r in entry["rigs"]:
        t = tables[learned["best"]][r["seed"]]
        about = {"run": MOVE_FILE_RUN, "move": "best_move.toml (fastest_move --learn)", "t0_s": plan.t0_s,
                 "record_s": plan.record_s, "seed": r["seed"], "trial": r["chosen_trial"],
                 "experiment_seed": ctx_seed, "rig": "simulated"}
        path = Feedforward(learned["fs_hz"], t[ROW_F], t[ROW_C], about).save(
            folder / FEEDFORWARD_FILE.format(seed=r["seed"]))
        names.append(path.name)
    return names


def _ms(x: float) -> str:
    return f"{x * 1e3:.1f}" if isinstance(x, float) and math.isfinite(x) else "-"


def _range(vals: list[float]) -> str:
    fin = [v for v in vals if isinstance(v, float) and math.isfinite(v)]
    if not fin:
        return "-"
    med = float(np.median(vals)) if len(fin) == len(vals) else math.nan
    some = "" if len(fin) == len(vals) else " some unsettled"
    return f"{_ms(med)} ({_ms(min(fin))}-{_ms(max(fin))}){some}"


def table(learned: dict) -> list[str]:
    """ms, median (range) over the rigs: each learned move without the table (trial 0) and with it
    on the fresh trials; the tuning trial whose table was kept, per rig."""
    rows = ["| move | search | +-10 nm, trial 0 (no table) | +-10 nm, fresh trials | +-30 nm, fresh trials "
            "| peak force, fresh (N) | tables of trials | verdict |", "|---|---|---|---|---|---|---|---|"]
    for i, e in enumerate(learned["candidates"]):
        zero = [r["tuning"][0]["positioning_10nm_s"] for r in e["rigs"]]
        fresh = [t for r in e["rigs"] for t in r["judging"]]
        force = max((t["max_force_N"] for t in fresh), default=math.nan)
        verdict = ("learned best" if i == learned["best"] else e.get("rejected") or "slower")
        status = e["from"] if e["from"] != "search" else f"search ({e['search_status']})"
        rows.append(
            f"| {_ms(e['move_s'])} | {status} | "
            f"{_range(zero)} | {_range([t['positioning_10nm_s'] for t in fresh])} | "
            f"{_range([t['positioning_30nm_s'] for t in fresh])} | {force:.0f} | "
            f"{'/'.join(str(r['chosen_trial']) for r in e['rigs'])} | {verdict} |")
    return rows
