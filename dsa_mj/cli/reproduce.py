"""``dsa-mj reproduce``: every experiment, then the paper-vs-simulation table (docs/design.md §6).

The experiments and their rows come from the registry (experiments/registry.py). The static ones
run once with ``options.seed``; those declared ``dynamic`` (control_comparison, fast_positioning)
run once per seed; a ``study`` (fastest_move) is not part of the reproduction and is not run.
With ``--controller`` (your controller, experiments/user_controller.py: checked once, first) only
the experiments that take one run (``Experiment.takes_controller``), with it; the others' rows say
they were not run.
The first seed's runs go to ``OUT/NAME/`` with the chosen recording mode; further seeds go to
``OUT/seeds/seed_N/NAME/`` without recordings (they only feed the spread). Jobs run on the sweep's
engine (dsa_mj/sweep/cluster.py): a local dask cluster of at most two worker processes (the machine has
two cores).

``OUT/report.md`` (dsa_mj/cli/reproduce_report.py) has one row per declared report row (docs/design.md §6's,
in its order; each check names the row it feeds): the paper's value, the simulated value (median
and range over the seeds) in human units, and whether it agrees, with a summary line on top and
each differing row's reasons once below; then Table 2 beside the paper's and the figures. A
physical mismatch is a result, not an error: the exit code is non-zero only if an experiment
raised or a run of one stopped early (an end stop, a trip: its result is "stopped", its rows
"not evaluated (stopped)"). An experiment whose module is not written yet is reported as missing.

Stopping: reproduce holds ``OUT/reproduce.lock`` (a second reproduce into OUT is refused in one
line); every job writes its run folder atomically (dsa_mj/runtime/runfolder.py) and the report is written
atomically. After SIGINT / SIGTERM no further job starts (jobs are handed to the workers one per
free worker); each worker is asked to stop (no signal reaches a dask task: the request is a flag
its run polls) and its run stops as ``dsa-mj run``'s does (kept as ``OUT/NAME.interrupted``,
marked); the report is still written, every check of an interrupted or unstarted job "not
evaluated"; the exit code is 130 / 143.
"""

from __future__ import annotations

import math
import signal
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

from dsa_mj.cli.reproduce_report import build_rows, terminal_report, write_report
from dsa_mj.runtime.interrupts import (
    Interrupted,
    interrupt_behind,
    interrupt_requested,
    interruption,
    requested_signal,
    signal_name,
)
from dsa_mj.runtime.runfolder import FolderLock
from dsa_mj.sweep import cluster
from experiments.common import RunOptions
from experiments.registry import SUITE, Experiment, Row
from experiments.run import (
    ExperimentRun,
    ExperimentStopped,
    RunInterrupted,
    execute_experiment,
    live_viewer,
    prepare_controller,
    unevaluated_run,
)

WORKERS = 2  # the machine's cores

#: the report's row computed here, not by an experiment: (10) is a property of the design
DESIGN = "design"
DESIGN_ROWS = (Row("observability", "observability (10)", "det = k^2/m_f^2"),)
#: the order of docs/design.md §6's table; the rows of experiments added since follow, in registry order
REPORT_ORDER = ("fine_loop_margins", "sensitivity", "observability", "frf_fit", "friction_histogram",
                "open_loop_x_f", "static_precision", "disturbance_reduction", "tr3_error_in_motion",
                "tr3_relative", "tr12_relative", "table2", "error_in_motion", "kalman_error", "speed_limit")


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
    """How a job ended: ``run`` (its result; an interrupted or stopped one's checks are not
    evaluated), ``error`` (it raised), ``stopped`` (a loop run of it stopped early: its line),
    ``interrupted`` (the signal's name, if one stopped it or kept it from starting: then
    ``started`` says which)."""

    job: Job
    run: ExperimentRun | None = None
    error: str | None = None
    wall_s: float = 0.0
    interrupted: str | None = None
    started: bool = True
    stopped: str | None = None

    @property
    def status(self) -> str:
        if self.error is not None:
            return f"ERROR {self.error}"
        if self.stopped is not None:
            return f"STOPPED {self.stopped}"
        if self.interrupted is not None:
            return f"interrupted ({self.interrupted})" if self.started else "not started"
        return "ok"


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


def execute_job(job: Job, options: RunOptions) -> Outcome:
    """One job, on a worker of the cluster (or in this process for ``--rerun spawn``). An
    interrupt (a signal here; in a worker, the stop this process requests there: no signal
    reaches a dask task's thread) stops its run as it stops ``dsa-mj run``: an interrupted outcome."""
    t0 = time.perf_counter()
    opts = replace(options, seed=job.seed, out=job.out, rerun=job.rerun, quiet=True)
    try:
        return Outcome(job, run=execute_experiment(job.name, opts), wall_s=time.perf_counter() - t0)
    except RunInterrupted as e:  # its result.json is written, marked
        return Outcome(job, run=e.run, interrupted=signal_name(e.signum), wall_s=time.perf_counter() - t0)
    except ExperimentStopped as e:  # a loop run stopped early: its result.json is written, "stopped"
        return Outcome(job, run=e.run, stopped=str(e), wall_s=time.perf_counter() - t0)
    except KeyboardInterrupt as e:  # before it started (or before its result could be written)
        return Outcome(job, interrupted=signal_name(interruption(e)), started=False,
                       wall_s=time.perf_counter() - t0)
    except Exception as e:  # reported, and the exit code says so; the other jobs go on
        cause = interrupt_behind(e)  # a signal that surfaced through a C extension (numba)
        if cause is not None:
            return Outcome(job, interrupted=signal_name(interruption(cause)), started=False,
                           wall_s=time.perf_counter() - t0)
        return Outcome(job, error=_error_text(e), wall_s=time.perf_counter() - t0)


def run_jobs(jobs: list[Job], options: RunOptions, workers: int = WORKERS) -> list[Outcome]:
    """Run the jobs on a local cluster of at most ``workers`` processes (dsa_mj/sweep/cluster.py): a bar
    over the runs with ETA on a terminal, and a line as each one ends (on a pipe, only the lines).

    Jobs are handed out one per free worker, so after SIGINT / SIGTERM none starts: this process
    asks each worker to stop (:func:`dsa_mj.runtime.interrupts.request_stop`; its run stops at the next
    tick, or at the experiment's next progress line), their outcomes come back interrupted, and
    the jobs not started are outcomes too (``started=False``). A second signal while waiting for
    them cancels them (the cluster's shutdown ends their processes)."""
    from dsa_mj.runtime.progress import Progress

    t_start = time.perf_counter()
    outcomes: list[Outcome] = []
    bar = Progress(max(1, len(jobs)), "runs", name="reproduce", label="", decimals=0, quiet=options.quiet,
                   plain_counts=False)

    def done(o: Outcome) -> None:
        outcomes.append(o)
        bar.line(f"{len(outcomes)}/{len(jobs)} {o.job.label}: {o.status} ({o.wall_s:.1f} s, "
                 f"{time.perf_counter() - t_start:.0f} s total)")
        bar.update(1)

    stop_signal: int | None = None
    local = [j for j in jobs if j.rerun == "spawn"]  # a live viewer is spawned from this process
    with bar:
        queue = [j for j in jobs if j.rerun != "spawn"]
        bar.line(f"{len(jobs)} runs in {workers} processes")
        if queue:
            n = max(1, min(workers, len(queue)))

            def ended(job: Job, outcome: Outcome | None, error: str | None) -> None:
                done(outcome if error is None else Outcome(job, error=error))  # error: it could not run

            def stopping(signum: int, running: int, queued: int) -> None:
                bar.line(f"interrupted by {signal_name(signum)}: stopping {running} run(s) handed to the "
                         f"workers, {queued} not started")

            with cluster.open_client(workers=n) as client:
                stop_signal = cluster.run_tasks(client, execute_job, queue,
                                                lambda j: f"{j.name}-seed{j.seed}",
                                                ended, options, slots=n, on_stop=stopping)
        for j in local:
            if interrupt_requested() or any(o.interrupted for o in outcomes):
                break
            done(execute_job(j, options))
    ran = {o.job for o in outcomes}  # (workers send back copies: compared by value)
    stop_signal = stop_signal or requested_signal()
    signal_text = (signal_name(stop_signal) if stop_signal else
                   next((o.interrupted for o in outcomes if o.interrupted), "SIGINT"))
    for j in jobs:  # interrupted before they started
        if j not in ran:
            outcomes.append(Outcome(j, interrupted=signal_text, started=False))
    return outcomes


# -- the report ------------------------------------------------------------------------------

def observability_checks(params=None) -> ExperimentRun:
    """(10) on the controller's model: det U_o = k^2/m_f^2 (to 1e-9), and 0 for zero stiffness.

    No experiment writes it (it is a property of the design), so it is computed here, as a
    result with the experiments' ``checks`` layout, for the row "observability".
    params: the RigParams the model is taken from (default: the nominal rig).
    """
    from dsa_mj.design import observability_determinant
    from dsa_mj.design.params import NominalModel
    from dsa_mj.params import RigParams

    model = NominalModel.from_rig(params or RigParams.default())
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
    """Run every experiment, write OUT/report.md, print the table; 1 if an experiment raised or a run
    of one stopped early (its rows "not evaluated (stopped)"), else 0.
    After SIGINT / SIGTERM the report is written and :class:`dsa_mj.runtime.interrupts.Interrupted` raised.

    options: the common run options (out, rerun, seed of the static experiments, ...); with
        ``rerun="web"`` the first seed's runs stream to one web viewer served here (URL printed).
    seeds: seeds of the dynamic experiments (default ``[options.seed]``); duplicates are dropped.
    With ``options.controller`` (checked first, in one line) only the experiments that take a
    controller run, with it; the others' rows say they were not run.
    """
    if options.trajectory is not None:
        raise SystemExit("reproduce runs the paper's trajectories; run a move file with "
                         "`dsa-mj run fast_positioning --trajectory FILE`")
    options.require_arm("reproduce")  # before any job: every one would refuse
    user = prepare_controller(options)  # one line now, not one per job from the workers
    if user is not None and not options.quiet:
        print(f"reproduce: controller {user.label} in the experiments that take one; the others are not run "
              "(their checks are about the rig or the paper's own controllers)", file=sys.stderr, flush=True)
    with live_viewer(options, Path(options.out) / "NAME") as options:  # --rerun web: one viewer for all
        return reproduce_all(options, list(dict.fromkeys(seeds if seeds else [options.seed])))


def reproduce_all(options: RunOptions, seeds: list[int]) -> int:
    """:func:`reproduce` with its viewer (if any) running and the seeds deduplicated."""
    t0 = time.perf_counter()
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out / "reproduce.lock", f"{out} (reproduce)"):
        return _reproduce(options, seeds, out, t0)


def _reproduce(options: RunOptions, seeds: list[int], out: Path, t0: float) -> int:
    experiments, problems = declarations()
    if options.controller is not None:  # your controller: only the experiments whose checks apply to it
        for e in experiments:
            if not e.takes_controller:
                problems[e.name] = (f"not run with --controller {options.controller} (its checks are about "
                                    "the rig or the paper's own controllers)")
        experiments = [e for e in experiments if e.takes_controller]
    errors = [f"{name}: {why}" for name, why in problems.items() if why.startswith("error")]
    outcomes = run_jobs(plan(options, seeds, experiments), options)
    results: dict[str, list[ExperimentRun]] = {}
    order = {s: i for i, s in enumerate(seeds)}
    for o in sorted(outcomes, key=lambda o: (o.job.name, order.get(o.job.seed, -1))):
        if o.error is not None:
            errors.append(f"{o.job.label}: {o.error}")
            problems.setdefault(o.job.name, f"error: {o.error}")
        elif o.run is not None:
            if o.stopped is not None:  # reported as stopped (its checks not evaluated), and exit 1
                errors.append(f"{o.job.label}: {o.stopped}")
            results.setdefault(o.job.name, []).append(o.run)
        else:  # interrupted before it started, or before its result was written
            results.setdefault(o.job.name, []).append(unevaluated_run(SUITE[o.job.name], o.status))
    try:
        results[DESIGN] = [observability_checks()]
    except Exception as e:  # reported like a failed experiment
        errors.append(f"{DESIGN}: {e}")
        problems[DESIGN] = f"error: {e}"
    rows = build_rows(report_rows(experiments), results, problems)
    wall_s = time.perf_counter() - t0
    write_report(out, rows, results, seeds, wall_s)
    if not options.quiet:
        print(terminal_report(out, rows, results, seeds, wall_s))
        print(f"wrote {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    for e in errors:
        print(f"reproduce: {e}", file=sys.stderr)
    stopped = next((o.interrupted for o in outcomes if o.interrupted in signal.Signals.__members__), None)
    if stopped is not None:  # the report is written; the command ends as interrupted (130 / 143)
        raise Interrupted(signal.Signals[stopped])
    return 1 if errors else 0
