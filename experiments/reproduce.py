"""``dsa-mj reproduce``: every experiment, then the paper-vs-simulation table (DESIGN section 6).

The experiments and their rows come from the registry (experiments/registry.py). The static ones
run once with ``options.seed``; those declared ``dynamic`` (control_comparison, fast_positioning)
run once per seed; a ``study`` (fastest_move) is not part of the reproduction and is not run.
The first seed's runs go to ``OUT/NAME/`` with the chosen recording mode; further seeds go to
``OUT/seeds/seed_N/NAME/`` without recordings (they only feed the spread). Jobs run on the sweep's
engine (dsa_mj/cluster.py): a local dask cluster of at most two worker processes (the machine has
two cores).

``OUT/report.md`` (experiments/report.py) has one row per declared report row (DESIGN section 6's,
in its order; each check names the row it feeds): the paper's value, the simulated value (median
and range over the seeds) in human units, and whether it agrees, with a summary line on top and
each differing row's reasons once below; then Table 2 beside the paper's and the figures. A
physical mismatch is a result, not an error: the exit code is non-zero only if an experiment
raised. An experiment whose module is not written yet is reported as missing.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

from dsa_mj import cluster
from experiments.common import ExperimentRun, RunOptions, execute_experiment, live_viewer
from experiments.registry import SUITE, Experiment, Row
from experiments.report import build_rows, write_report

WORKERS = 2  # the machine's cores

#: the report's row computed here, not by an experiment: (10) is a property of the design
DESIGN = "design"
DESIGN_ROWS = (Row("observability", "observability (10)", "det = k^2/m_f^2"),)
#: the order of DESIGN section 6's table; the rows of experiments added since follow, in registry order
REPORT_ORDER = ("fine_loop_margins", "sensitivity", "observability", "frf_fit", "friction_histogram",
                "open_loop_x_f", "static_precision", "disturbance_reduction", "tr3_error_in_motion",
                "tr3_relative", "tr12_relative", "table2", "error_in_motion", "kalman_error", "speed_limit")
TABLE2_KEYS = ("settling_30nm_s", "positioning_30nm_s", "settling_10nm_s", "positioning_10nm_s")


def _error_text(e: BaseException) -> str:
    return traceback.format_exception_only(type(e), e)[-1].strip()


def declarations() -> tuple[list[Experiment], dict[str, str]]:
    """The registered experiments that reproduce runs (every one but the studies), and why the
    others cannot run: {name: "missing: ..." or "error: ..."} (a module not written yet, or one
    that fails to import)."""
    found: list[Experiment] = []
    problems: dict[str, str] = {}
    for name in SUITE.names():
        if not SUITE.available(name):
            problems[name] = f"missing: experiments/{name}.py is not written yet"
            continue
        try:
            declared = SUITE[name]
        except Exception as e:  # reported like a failed experiment; the others go on
            problems[name] = f"error: {_error_text(e)}"
            continue
        if not declared.study:
            found.append(declared)
    return found, problems


def report_rows(experiments: list[Experiment]) -> list[tuple[str, Row]]:
    """(experiment name, row) for every row of the report: the experiments' declared rows and the
    design's, in :data:`REPORT_ORDER` (rows it does not name follow in registry order)."""
    rows = [(DESIGN, r) for r in DESIGN_ROWS] + [(e.name, r) for e in experiments for r in e.rows]
    ids = [r.id for _, r in rows]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise ValueError(f"report row ids declared twice: {', '.join(repeated)}")
    rank = {row_id: i for i, row_id in enumerate(REPORT_ORDER)}
    return sorted(rows, key=lambda er: rank.get(er[1].id, len(rank)))  # stable: registry order after


@dataclass(frozen=True)
class Job:
    name: str
    seed: int
    out: Path
    rerun: str

    @property
    def label(self) -> str:
        return f"{self.name} (seed {self.seed})"


@dataclass
class Outcome:
    job: Job
    run: ExperimentRun | None = None
    error: str | None = None
    wall_s: float = 0.0


def plan(options: RunOptions, seeds: list[int], experiments: list[Experiment]) -> list[Job]:
    """The jobs: static experiments once, dynamic ones once per seed (the first one recorded)."""
    out = Path(options.out)
    jobs = [Job(e.name, options.seed, out, options.rerun) for e in experiments if not e.dynamic]
    for i, seed in enumerate(seeds):
        for e in experiments:
            if e.dynamic:
                jobs.append(Job(e.name, seed, out, options.rerun) if i == 0
                            else Job(e.name, seed, out / "seeds" / f"seed_{seed}", "off"))
    return jobs


def _execute(job: Job, options: RunOptions) -> Outcome:
    t0 = time.perf_counter()
    opts = replace(options, seed=job.seed, out=job.out, rerun=job.rerun, quiet=True)
    try:
        return Outcome(job, run=execute_experiment(job.name, opts), wall_s=time.perf_counter() - t0)
    except BaseException as e:  # reported, and the exit code says so; the other jobs go on
        if isinstance(e, KeyboardInterrupt):
            raise
        return Outcome(job, error=_error_text(e), wall_s=time.perf_counter() - t0)


def run_jobs(jobs: list[Job], options: RunOptions, workers: int = WORKERS) -> list[Outcome]:
    """Run the jobs (at most ``workers`` processes): a bar over the runs with ETA on a terminal, and
    a line as each one ends (on a pipe, only the lines)."""
    from dsa_mj.progress import Progress

    t_start = time.perf_counter()
    outcomes: list[Outcome] = []
    bar = Progress(max(1, len(jobs)), "runs", name="reproduce", label="", decimals=0, quiet=options.quiet,
                   plain_counts=False)

    def done(o: Outcome) -> None:
        outcomes.append(o)
        status = "ok" if o.error is None else f"ERROR {o.error}"
        bar.line(f"{len(outcomes)}/{len(jobs)} {o.job.label}: {status} ({o.wall_s:.1f} s, "
                 f"{time.perf_counter() - t_start:.0f} s total)")
        bar.update(1)

    local = [j for j in jobs if j.rerun == "spawn"]  # a live viewer is spawned from this process
    pooled = [j for j in jobs if j.rerun != "spawn"]
    with bar:
        bar.line(f"{len(jobs)} runs in {workers} processes")
        if pooled:
            with cluster.open_client(workers=max(1, min(workers, len(pooled)))) as client:
                cluster.run_tasks(client, _execute, pooled, lambda j: f"{j.name}-seed{j.seed}",
                                  lambda j, o, error: done(o if error is None else Outcome(j, error=error)),
                                  options)
        for j in local:
            done(_execute(j, options))
    return outcomes


# -- the report ------------------------------------------------------------------------------

def observability_checks(params=None) -> ExperimentRun:
    """(10) on the controller's model: det U_o = k^2/m_f^2 (to 1e-9), and 0 for zero stiffness.

    No experiment writes it (it is a property of the design), so it is computed here, as a
    result with the experiments' ``checks`` layout, for the row "observability".
    params: the RigParams the model is taken from (default: the nominal rig).
    """
    from dsa_mj.design import observability_determinant
    from dsa_mj.params import PlantModel, RigParams

    model = PlantModel.from_rig(params or RigParams.default())
    det, closed = observability_determinant(model), model.k**2 / model.m_f**2
    det0 = observability_determinant(replace(model, k=0.0))
    checks = [
        {"name": "observability det U_o (10)", "paper": closed, "sim": det, "unit": "1/s^4",
         "tolerance": "1e-9 rel", "pass": math.isclose(det, closed, rel_tol=1e-9)},
        {"name": "observability det U_o, zero stiffness", "paper": 0.0, "sim": det0, "unit": "1/s^4",
         "tolerance": "1e-9 of k^2/m_f^2", "pass": abs(det0) <= 1e-9 * closed},
    ]
    return ExperimentRun(result={"checks": checks}, rows=("observability",) * len(checks))


def reproduce(options: RunOptions, seeds: list[int] | None) -> int:
    """Run every experiment, write OUT/report.md, print the table; 1 if an experiment raised, else 0.

    options: the common run options (out, rerun, seed of the static experiments, ...); with
        ``rerun="web"`` the first seed's runs stream to one web viewer served here (URL printed).
    seeds: seeds of the dynamic experiments (default ``[options.seed]``); duplicates are dropped.
    """
    if options.trajectory is not None:
        raise SystemExit("reproduce runs the paper's trajectories; run a move file with "
                         "`dsa-mj run fast_positioning --trajectory FILE`")
    with live_viewer(options, Path(options.out) / "NAME") as options:  # --rerun web: one viewer for all
        return reproduce_all(options, list(dict.fromkeys(seeds if seeds else [options.seed])))


def reproduce_all(options: RunOptions, seeds: list[int]) -> int:
    """:func:`reproduce` with its viewer (if any) running and the seeds deduplicated."""
    t0 = time.perf_counter()
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    experiments, problems = declarations()
    errors = [f"{name}: {why}" for name, why in problems.items() if why.startswith("error")]
    try:
        with cluster.interruptible():
            outcomes = run_jobs(plan(options, seeds, experiments), options)
    except cluster.Interrupted as e:
        print(f"reproduce: interrupted by {e}; no report written", file=sys.stderr)
        return e.exit_code
    results: dict[str, list[ExperimentRun]] = {}
    order = {s: i for i, s in enumerate(seeds)}
    for o in sorted(outcomes, key=lambda o: (o.job.name, order.get(o.job.seed, -1))):
        if o.error is not None:
            errors.append(f"{o.job.label}: {o.error}")
            problems.setdefault(o.job.name, f"error: {o.error}")
        else:
            results.setdefault(o.job.name, []).append(o.run)
    try:
        results[DESIGN] = [observability_checks()]
    except Exception as e:  # reported like a failed experiment
        errors.append(f"{DESIGN}: {e}")
        problems[DESIGN] = f"error: {e}"
    rows = build_rows(report_rows(experiments), results, problems)
    text = write_report(out, rows, results, seeds, time.perf_counter() - t0)
    if not options.quiet:
        print(text)
        print(f"wrote {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    for e in errors:
        print(f"reproduce: {e}", file=sys.stderr)
    return 1 if errors else 0
