"""The search behind ``fastest_move``: ruckig limits -> closed-loop runs -> feasible or rejected.

A candidate is a set of :class:`~dsa_mj.trajectory.optimal.JerkLimits` (speed, acceleration while
speeding up and while braking, jerk). It runs 100 mm on the simulated rig with the paper's
controllers (tamed PID + SMC, compiled loop) on each tuning seed, on a short record: the move,
then :attr:`Horizon.rest_from_s` for settling, then :attr:`Horizon.rest_s` at rest, where the
static precision is read. It is FEASIBLE only if on every tuning seed the run completes (no end
stop, no lock loss, no force-saturation stop), the error settles into +-10 nm within the record,
and the measured peaks keep their margins (:class:`Margins`): speed of x_f, coarse force, x_f - x_c
and the static r - x_f. Otherwise it is REJECTED with the binding limit and the seed; a rejected
candidate gets no objective value at all. The seeds run in turn, and a candidate stops early once
one seed rejects it, or once one seed alone puts it behind the best feasible candidate so far
(PRUNED: the objective is a worst case over the seeds, so it cannot win; exact, not a heuristic).

The objective of a feasible candidate is the worst tuning seed's +-10 nm positioning time, with the
worst +-30 nm positioning time as a tie-break (weight :data:`TIE_BREAK_30NM`): minimise into
+-10 nm, then into +-30 nm.

Optimiser: scipy's differential evolution over (v, a, a_brake, log10 j) within bounds scaled to the
rig's limits. Why: the objective is a settling time, piecewise constant and jumping by half a
period of the 240 Hz frame ring when the last excursion of the error drops into the band, so
there is no gradient to follow; DE needs none, searches globally, is reproducible from its seed,
and treats the constraints by Lampinen's feasibility rules (``constraints=``): a feasible candidate
always beats an infeasible one, two infeasible ones compare by violation only, so the limits are
never traded against time (no penalty). Every evaluation is recorded (:class:`Candidate`); the
answer is the best feasible one among them.

This module runs the simulation only (never the lab rig).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import NonlinearConstraint, differential_evolution

from dsa_mj import paper
from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.design.params import DesignParams
from dsa_mj.loop import LoopLimits, LoopResult, StopReason, run_loop
from dsa_mj.loop.feedforward import Feedforward
from dsa_mj.measure import timedomain
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import TRAVEL_DISTANCE_M
from dsa_mj.trajectory.optimal import JerkLimits, time_optimal
from experiments.fast_positioning import BANDS_M, lost_lock

#: the search's own seeds: fixed, and never an evaluation seed
TUNING_SEEDS = (1000, 1001, 1002)
N_EVALUATION_SEEDS = 5
TIE_BREAK_30NM = 0.01  # objective = worst p10 + this x worst p30 (s): p30 only breaks ties

# Margins to the rig's limits (fractions of them), fixed before any search:
SPEED_FRACTION = 0.95  # x_f below 95 % of the interferometer's lock limit (0.38 of 0.40 m/s)
FORCE_FRACTION = 0.90  # peak coarse force below 90 % of the motor's cap (225 of 250 N)
STROKE_FRACTION = 0.5  # |x_f - x_c| below half the fine stroke (docs/design.md §6: < 0.5 mm)
#: a move admitted for learning (shortest_moves) may ask, without a table, up to this fraction of the
#: motor's cap (247.5 of 250 N): never saturated, so the run is the move's own; a learned table lowers
#: the peak (the SMC asks less at the stop), and the table is kept only within FORCE_FRACTION
LEARNING_FORCE_FRACTION = 0.99

# Search bounds, relative to the rig: speed, accelerations (of the force cap on the coarse mass),
# jerk (per unit of that acceleration, 1/s)
V_RANGE = (0.5, 1.0)  # x the speed margin
A_RANGE = (0.2, 1.0)  # x F_max / m_c
J_PER_A_RANGE_HZ = (10.0, 1000.0)  # a jerk phase of 100 ms .. 1 ms (the 240 Hz frame mode: ~4 ms)
KINEMATIC = ("speed", "force", "stroke")  # the limits a faster move runs into (static: the noise floor)
#: the figures of one evaluated run that candidates and the study's summary report (s, m/s, N, m)
RUN_FIGURES = (
    "positioning_10nm_s",
    "positioning_30nm_s",
    "settling_10nm_s",
    "settling_30nm_s",
    "max_speed_m_per_s",
    "max_force_N",
    "max_abs_rel_m",
    "static_pp_m",
)
PARAMETERS = ("v_max_m_per_s", "a_max_m_per_s2", "a_brake_max_m_per_s2", "log10_j_max_m_per_s3")


@dataclass(frozen=True)
class Margins:
    """The limits a candidate must keep on every seed, SI units."""

    speed_m_per_s: float
    force_N: float
    rel_m: float
    static_pp_m: float

    @classmethod
    def from_rig(cls, params: RigParams) -> Margins:
        return cls(
            speed_m_per_s=SPEED_FRACTION * params.sensor.v_max_m_per_s,
            force_N=FORCE_FRACTION * params.coarse.F_max_N,
            rel_m=STROKE_FRACTION * params.fine.stroke_m,
            static_pp_m=paper.STATIC_PP_M,  # static r - x_f within +-2.5 nm (Sec. 5.2), peak to peak
        )

    def before_learning(self, params: RigParams) -> Margins:
        """The margins a move's run without a table must keep to be learned (:func:`shortest_moves`):
        these, the force margin widened to LEARNING_FORCE_FRACTION of the motor's cap
        (``params.coarse.F_max_N``, N)."""
        return replace(self, force_N=LEARNING_FORCE_FRACTION * params.coarse.F_max_N)

    def static_ratio(self, pp_m: float) -> float:
        """Static pp / its bound; inf if nan."""
        return pp_m / self.static_pp_m if math.isfinite(pp_m) else math.inf

    def static_ok(self, pp_m: float) -> bool:
        """Within the bound (``timedomain.within``: a pp of exactly 4 counts is 5 nm, whichever way
        r - x_f rounds)."""
        return bool(timedomain.within(pp_m, self.static_pp_m))

    def to_dict(self) -> dict[str, float]:
        return {
            "speed_m_per_s": self.speed_m_per_s,
            "force_N": self.force_N,
            "rel_m": self.rel_m,
            "static_pp_m": self.static_pp_m,
        }


@dataclass(frozen=True)
class Horizon:
    """Record layout of a search run, s: start the move at t0_s; after arrival, rest_from_s to
    settle, then rest_s at rest (the static window)."""

    t0_s: float
    rest_from_s: float
    rest_s: float

    def record_s(self, move_s: float) -> float:
        return self.t0_s + move_s + self.rest_from_s + self.rest_s


SEARCH_HORIZON = Horizon(t0_s=0.05, rest_from_s=0.1, rest_s=0.15)
SMOKE_HORIZON = Horizon(t0_s=0.02, rest_from_s=0.03, rest_s=0.03)


def evaluation_seeds(seed: int) -> tuple[int, ...]:
    """The evaluation seeds seed .. seed+4; ValueError if they meet the tuning seeds."""
    seeds = tuple(range(seed, seed + N_EVALUATION_SEEDS))
    shared = sorted(set(seeds) & set(TUNING_SEEDS))
    if shared:
        raise ValueError(
            f"--seed {seed} gives evaluation seeds {seeds[0]}..{seeds[-1]}, which include the "
            f"tuning seed(s) {shared}; choose --seed < {min(TUNING_SEEDS) - N_EVALUATION_SEEDS + 1}"
            f" or > {max(TUNING_SEEDS)}"
        )
    return seeds


@dataclass(frozen=True)
class Bench:
    """What every run of the search is made on: the simulated rig's parameters, those the
    controllers are designed from (``--design-config``; by default the very same) and the
    controllers' design constants (None: the paper's, ``DesignParams()``)."""

    params: RigParams
    design_params: RigParams
    design: DesignParams | None = None

    @classmethod
    def of(cls, params: RigParams, design_params: RigParams | None = None) -> Bench:
        return cls(params=params, design_params=params if design_params is None else design_params)

    def with_params(self, params: RigParams) -> Bench:
        """Another rig; the controllers are designed from it too unless they had a design rig of
        their own (model mismatch stays mismatch)."""
        own = self.design_params == self.params
        return Bench(params=params, design_params=params if own else self.design_params, design=self.design)

    def with_design_changes(self, **change) -> Bench:
        """The same bench with some design constants changed (DesignParams field names), the others
        kept: this bench's own, or the paper's if it has none."""
        return replace(self, design=replace(self.design or DesignParams(), **change))

    def controller(self) -> DSAController:
        """A fresh controller of the paper's (tamed PID + SMC), designed from ``design_params``."""
        return DSAController(make_design(params=self.design_params, design=self.design))

    def run(self, traj, seed: int, duration_s: float, recorder=None, trial: int = 0,
            feedforward: Feedforward | None = None) -> LoopResult:
        """One closed-loop run of ``traj`` on a fresh plant seeded ``seed`` (its ``trial``: the same
        rig, new floor and sensor noise) with the paper's controllers and ``feedforward`` (a learned
        table, or none); the compiled loop, unless a per-tick recorder forces otherwise."""
        return run_loop(Plant(self.params, seed=seed, trial=trial), self.controller(), traj, duration_s,
                        LoopLimits.from_rig(self.params), recorder=recorder, feedforward=feedforward)


def measure(res: LoopResult, traj, K_ac_N_per_V: float, rest_from_s: float) -> dict:
    """Per-run figures of a search run (SI): settling/positioning in each band (nan if not settled
    or not arrived), peaks (speed of x_f, coarse force, |x_f - x_c|), static pp over the record
    from rest_from_s after arrival, and the stop reason."""
    t, e = res.t, res["e"]
    arrived = res.completed and t.size > 0 and traj.t_end_s <= t[-1]
    out: dict = {}
    for band, width in BANDS_M.items():
        s = timedomain.settling_time(t, e, width, traj.t_end_s) if arrived else math.nan
        out[f"settling_{band}_s"] = s
        out[f"positioning_{band}_s"] = traj.duration_s + s
    rest = t >= traj.t_end_s + rest_from_s
    out["static_pp_m"] = timedomain.peak_to_peak(e[rest]) if arrived and rest.any() else math.nan
    out["max_speed_m_per_s"] = float(np.abs(np.diff(res["x_f"])).max() * res.fs) if res.ticks > 1 else 0.0
    out["max_force_N"] = timedomain.max_abs(res["u_c"]) * K_ac_N_per_V if res.ticks else 0.0
    out["max_abs_rel_m"] = timedomain.max_abs(res["rel"]) if res.ticks else 0.0
    out["stop"] = res.reason.value
    return out


def judge(run: dict, margins: Margins, settle: bool = True) -> tuple[str, dict[str, float]]:
    """(the violated limits or "", the ratios measured / margin) of one run's figures. settle: False
    judges the kinematic limits (speed, force, stroke) and the run's stop only, not the static
    precision nor the settling (what a learned feedforward may change: :func:`shortest_moves`)."""
    ratios = {
        "speed": run["max_speed_m_per_s"] / margins.speed_m_per_s,
        "force": run["max_force_N"] / margins.force_N,
        "stroke": run["max_abs_rel_m"] / margins.rel_m,
        "static": margins.static_ratio(run["static_pp_m"]),
    }
    if lost_lock(run["stop"]):  # tripped on a tick the record does not hold (fast_positioning.LOCK_LOSS_NOTE)
        return f"speed (run stopped: {run['stop']}; the recorded peak understates it)", ratios
    if run["stop"] != StopReason.COMPLETED.value:
        return f"run stopped: {run['stop']}", ratios
    broken = sorted((k for k in KINEMATIC if not ratios[k] <= 1.0), key=lambda k: -ratios[k])
    if broken:  # every limit broken, the worst first
        return " + ".join(broken), ratios
    if not settle:
        return "", ratios
    if not margins.static_ok(run["static_pp_m"]):
        return "static", ratios
    if not math.isfinite(run["positioning_10nm_s"]):
        return "not settled into +-10 nm within the record", ratios
    return "", ratios


@dataclass
class Candidate:
    """One evaluated set of limits: the figures per tuning seed run and the verdict."""

    limits: JerkLimits
    move_s: float
    seeds: list[int] = field(default_factory=list)
    runs: list[dict] = field(default_factory=list)
    rejected: str = ""  # the binding limit and seed of a rejected candidate; "" if feasible
    pruned: str = ""  # why a candidate stopped early behind the best (feasible so far, not complete)
    nearest: str = ""  # not rejected: the kinematic limit (speed, force, stroke) nearest its margin
    ratios: dict[str, float] = field(default_factory=dict)  # worst over the seeds run

    @property
    def feasible(self) -> bool:
        """Run on every seed and kept every limit."""
        return not self.rejected and not self.pruned

    @property
    def status(self) -> str:
        return "rejected" if self.rejected else "pruned" if self.pruned else "feasible"

    def worst(self, key: str) -> float:
        return max(r[key] for r in self.runs)

    def median(self, key: str) -> float:
        return statistics.median(r[key] for r in self.runs)

    @property
    def objective_s(self) -> float:
        """Worst +-10 nm positioning time + TIE_BREAK_30NM x worst +-30 nm (s) over the seeds run (a
        lower bound of a pruned candidate's); inf if rejected."""
        if self.rejected:
            return math.inf
        return self.worst("positioning_10nm_s") + TIE_BREAK_30NM * self.worst("positioning_30nm_s")

    def to_dict(self) -> dict:
        d = {
            "limits": self.limits.to_dict(),
            "move_s": self.move_s,
            "status": self.status,
            "rejected": self.rejected,
            "pruned": self.pruned,
            "nearest_limit": self.nearest,
            "ratios_to_margin": self.ratios,
            "seeds": self.seeds,
            "stop": [r["stop"] for r in self.runs],
        }
        for k in RUN_FIGURES:
            d[k] = [r[k] for r in self.runs]
        return d


def evaluate_candidate(
    bench: Bench,
    limits: JerkLimits,
    seeds: Sequence[int],
    horizon: Horizon,
    margins: Margins,
    beat_s: float = math.inf,
    resume: Candidate | None = None,
    settle: bool = True,
) -> Candidate:
    """Run ``limits`` on each seed in turn and judge it; stop at the first seed that rejects it, or
    whose objective alone reaches ``beat_s`` (the best so far, s: then it is pruned).
    resume: a pruned candidate of the same limits to finish (the seeds it ran are not run again).
    settle: False judges the kinematic limits only (:func:`judge`)."""
    traj = time_optimal(0.0, TRAVEL_DISTANCE_M, limits, t0_s=horizon.t0_s, name="candidate")
    cand = resume if resume is not None else Candidate(limits=limits, move_s=traj.duration_s)
    cand.pruned = ""
    worst = dict(cand.ratios)
    todo = [s for s in seeds if s not in cand.seeds]
    for seed in todo:
        res = bench.run(traj, seed, horizon.record_s(traj.duration_s))
        run = measure(res, traj, bench.params.coarse.K_ac_N_per_V, horizon.rest_from_s)
        cand.seeds.append(seed)
        cand.runs.append(run)
        why, ratios = judge(run, margins, settle)
        worst = {k: max(v, worst.get(k, -math.inf)) for k, v in ratios.items()}
        if why:
            cand.rejected = f"{why} (seed {seed})"
            break
        if cand.objective_s >= beat_s and seed != todo[-1]:
            cand.pruned = f"behind the best after seed {seed}"
            break
    cand.ratios = worst
    if not cand.rejected:
        cand.nearest = max(KINEMATIC, key=worst.get)
    return cand


def bounds_for(params: RigParams, margins: Margins) -> list[tuple[float, float]]:
    """Search bounds of (v, a, a_brake, log10 j), SI, from the rig's limits."""
    a_cap = params.coarse.F_max_N / params.coarse.m_c_kg
    a_lo, a_hi = A_RANGE[0] * a_cap, A_RANGE[1] * a_cap
    return [
        (V_RANGE[0] * margins.speed_m_per_s, V_RANGE[1] * margins.speed_m_per_s),
        (a_lo, a_hi),
        (a_lo, a_hi),
        (math.log10(J_PER_A_RANGE_HZ[0] * a_lo), math.log10(J_PER_A_RANGE_HZ[1] * a_hi)),
    ]


def limits_of(x: Sequence[float]) -> JerkLimits:
    v, a, a_brake, log_j = (float(xi) for xi in x)
    return JerkLimits(
        v_max_m_per_s=v, a_max_m_per_s2=a, a_brake_max_m_per_s2=a_brake, j_max_m_per_s3=10.0**log_j
    )


@dataclass(frozen=True)
class Budget:
    """Differential evolution's size: popsize x 4 members, maxiter generations after the first;
    tol: its relative tolerance (scipy's, on the spread of the population's objective values)."""

    popsize: int
    maxiter: int
    rng_seed: int = 0
    tol: float = 0.01


SEARCH_BUDGET = Budget(popsize=4, maxiter=10)
SMOKE_BUDGET = Budget(popsize=1, maxiter=0)
#: :func:`shortest_moves`' budget: larger, as a candidate no shorter than the shortest kept is not run;
#: every generation run (tol 0): the moves differ by milliseconds, where the default 1 % of ~300 ms
#: stopped DE at generation 14 (2026-12-22: at 290.1 ms; all 61 generations: 286.8 ms)
SHORTEST_BUDGET = Budget(popsize=8, maxiter=60, tol=0.0)


@dataclass
class SearchResult:
    candidates: list[Candidate]
    best: Candidate | None
    message: str
    bounds: list[tuple[float, float]]

    @property
    def feasible(self) -> list[Candidate]:
        return [c for c in self.candidates if c.feasible]


def search(
    bench: Bench,
    margins: Margins,
    horizon: Horizon,
    budget: Budget,
    seeds: Sequence[int] = TUNING_SEEDS,
    progress: Callable[[str], None] | None = None,
    on_generation: Callable[[int], None] | None = None,
) -> SearchResult:
    """Differential evolution over the limits on the tuning seeds; every candidate kept.
    progress: a line per generation; on_generation: called with the number of generations done
    (a progress bar's count: at most ``budget.maxiter + 1``, fewer if the population converges)."""
    bounds = bounds_for(bench.params, margins)
    cache: dict[tuple[float, ...], Candidate] = {}
    order: list[Candidate] = []

    def best_so_far() -> Candidate | None:
        feas = [c for c in order if c.feasible]
        return min(feas, key=lambda c: c.objective_s) if feas else None

    def candidate(x) -> Candidate:
        key = tuple(float(xi) for xi in x)
        if key not in cache:
            best = best_so_far()
            cache[key] = evaluate_candidate(
                bench,
                limits_of(key),
                seeds,
                horizon,
                margins,
                beat_s=best.objective_s if best is not None else math.inf,
            )
            order.append(cache[key])
        return cache[key]

    def violation(x) -> np.ndarray:
        c = candidate(x)
        r = c.ratios
        # one entry per limit (excess > 0 when violated): scipy compares infeasible candidates by these
        other = (
            1.0 if c.rejected and not c.rejected.startswith(("speed", "force", "stroke", "static")) else 0.0
        )
        return np.array(
            [
                r["speed"] - 1.0,
                r["force"] - 1.0,
                r["stroke"] - 1.0,
                min(r["static"], 1e3) - 1.0 if c.rejected.startswith("static") else -1.0,
                other - 0.5,
            ]
        )

    generation = [0]

    def report(intermediate_result) -> None:
        generation[0] += 1
        if on_generation is not None:
            on_generation(generation[0])
        if progress is not None:
            best = best_so_far()
            n = {s: sum(c.status == s for c in order) for s in ("feasible", "rejected", "pruned")}
            head = (
                f"generation {generation[0]}: {len(order)} candidates ({n['feasible']} feasible, "
                f"{n['rejected']} rejected, {n['pruned']} pruned)"
            )
            progress(
                f"{head}, best: worst-seed +-10 nm positioning {best.worst('positioning_10nm_s') * 1e3:.1f}"
                " ms"
                if best
                else f"{head}, none feasible yet"
            )

    res = _evolve(lambda x: candidate(x).objective_s, bounds, budget, violation, report)
    return SearchResult(candidates=order, best=best_so_far(), message=str(res.message), bounds=bounds)


def shortest_moves(
    bench: Bench,
    margins: Margins,
    horizon: Horizon,
    budget: Budget,
    seeds: Sequence[int] = TUNING_SEEDS,
    progress: Callable[[str], None] | None = None,
) -> SearchResult:
    """Differential evolution over the same limits for the shortest move that keeps the kinematic
    margins (speed, stroke; the force below the motor's cap, :meth:`Margins.before_learning`) and
    completes on every tuning seed, however long it then takes to settle (``settle=False``): what a
    learned feedforward may take away (experiments/fastest_move/learned.py), the peak force over the
    margin included, as the table takes over part of what the SMC asks; the margins are judged again on
    the runs with the table. The objective is the move's duration, known before any run: a candidate no
    shorter than the shortest kept so far is not run (pruned: exact). ``best``: the shortest kept; the
    candidates' ``ratios`` are to the admission's margins (the force's to the widened one)."""
    bounds = bounds_for(bench.params, margins)
    admission = margins.before_learning(bench.params)
    cache: dict[tuple[float, ...], Candidate] = {}
    order: list[Candidate] = []

    def shortest() -> Candidate | None:
        kept = [c for c in order if c.feasible]
        return min(kept, key=lambda c: c.move_s) if kept else None

    def candidate(x) -> Candidate:
        key = tuple(float(xi) for xi in x)
        if key not in cache:
            limits = limits_of(key)
            best = shortest()
            move_s = time_optimal(0.0, TRAVEL_DISTANCE_M, limits).duration_s
            if best is not None and move_s >= best.move_s:
                c = Candidate(limits=limits, move_s=move_s, pruned="no shorter than the shortest kept")
                c.ratios = dict(best.ratios)  # not run: the shortest's (feasible) ratios stand in
            else:
                c = evaluate_candidate(bench, limits, seeds, horizon, admission, settle=False)
            cache[key] = c
            order.append(c)
        return cache[key]

    def objective(x) -> float:
        c = candidate(x)
        return math.inf if c.rejected else c.move_s

    def violation(x) -> np.ndarray:
        c = candidate(x)
        r = c.ratios
        stopped = 1.0 if c.rejected.startswith("run stopped") else 0.0
        return np.array([r["speed"] - 1.0, r["force"] - 1.0, r["stroke"] - 1.0, stopped - 0.5])

    generation = [0]

    def report(intermediate_result) -> None:
        generation[0] += 1
        if progress is not None:
            best = shortest()
            ran = sum(not c.pruned for c in order)
            progress(f"shortest moves, generation {generation[0]}: {len(order)} candidates ({ran} run), "
                     + (f"shortest kept {best.move_s * 1e3:.1f} ms" if best else "none kept yet"))

    res = _evolve(objective, bounds, budget, violation, report)
    return SearchResult(candidates=order, best=shortest(), message=str(res.message), bounds=bounds)


def _evolve(objective: Callable, bounds, budget: Budget, violation: Callable, report: Callable):
    """scipy's differential evolution as both searches run it: the budget's population, generations,
    seed and tolerance, no polishing, a Latin-hypercube start, the margins' violation <= 0 as the
    constraint, ``report`` after each generation."""
    return differential_evolution(objective, bounds, popsize=budget.popsize, maxiter=budget.maxiter,
                                  rng=np.random.default_rng(budget.rng_seed), tol=budget.tol, polish=False,
                                  init="latinhypercube",
                                  constraints=NonlinearConstraint(violation, -np.inf, 0.0), callback=report)


def pareto_front(cands: Sequence[Candidate], cost: Callable[[Candidate], float]) -> list[Candidate]:
    """The candidates (feasible or pruned) that no other beats in both the objective and ``cost``,
    sorted by cost (e.g. peak coarse force). A pruned candidate's figures are lower bounds."""
    pts = sorted((c for c in cands if not c.rejected), key=lambda c: (cost(c), c.objective_s))
    front, best = [], math.inf
    for c in pts:
        if c.objective_s < best:
            front.append(c)
            best = c.objective_s
    return front


def complete_fronts(
    result: SearchResult,
    costs: Sequence[Callable[[Candidate], float]],
    bench: Bench,
    margins: Margins,
    horizon: Horizon,
    seeds: Sequence[int] = TUNING_SEEDS,
    progress: Callable[[str], None] | None = None,
) -> dict[int, list[Candidate]]:
    """The Pareto fronts (one per cost) of fully evaluated feasible candidates: pruned candidates on a
    front are finished on the remaining seeds until every front holds complete ones only. Exact:
    finishing only raises a pruned candidate's worst-seed figures, so one that lower bounds show
    dominated stays dominated. Returns {index of the cost: front}."""
    finished = 0
    while True:
        fronts = {i: pareto_front(result.candidates, cost) for i, cost in enumerate(costs)}
        todo = {id(c): c for f in fronts.values() for c in f if c.pruned}
        if not todo:
            break
        for c in todo.values():
            evaluate_candidate(bench, c.limits, seeds, horizon, margins, resume=c)
            finished += 1
    if progress is not None:
        progress(f"Pareto fronts: {finished} pruned candidates finished on the remaining seeds")
    return fronts
