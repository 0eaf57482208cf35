"""``dsa-mj reproduce``: every experiment, then the paper-vs-simulation table (DESIGN section 6).

The experiments and their rows come from the registry (experiments/registry.py). The static ones
run once with ``options.seed``; those declared ``dynamic`` (control_comparison, fast_positioning)
run once per seed; a ``study`` (fastest_move) is not part of the reproduction and is not run.
The first seed's runs go to ``OUT/NAME/`` with the chosen recording mode; further seeds go to
``OUT/seeds/seed_N/NAME/`` without recordings (they only feed the spread). Jobs run on the sweep's
engine (dsa_mj/cluster.py): a local dask cluster of at most two worker processes (the machine has
two cores).

``OUT/report.md`` has one row per declared report row (DESIGN section 6's, in its order; each check
names the row it feeds): the paper's value, the simulated value
(median and range over the seeds), and pass or why it differs; then Table 2 beside the paper's
and links to the figures. A physical mismatch is a result, not an error: the exit code is
non-zero only if an experiment raised. An experiment whose module is not written yet is reported
as missing.

Stopping: reproduce holds ``OUT/reproduce.lock`` (a second reproduce into OUT is refused in one
line); every job writes its run folder atomically (dsa_mj/runfolder.py) and the report is written
atomically. After SIGINT / SIGTERM no further job starts (jobs are handed to the workers one per
free worker); each worker is asked to stop (no signal reaches a dask task: the request is a flag
its run polls) and its run stops as ``dsa-mj run``'s does (kept as ``OUT/NAME.interrupted``,
marked); the report is still written, every check of an interrupted or unstarted job "not
evaluated"; the exit code is 130 / 143.
"""

from __future__ import annotations

import math
import signal
import statistics
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dsa_mj import cluster, paper
from dsa_mj.interrupts import (
    Interrupted,
    interrupt_behind,
    interrupt_requested,
    interruption,
    request_stop,
    requested_signal,
    shielded,
    signal_name,
)
from dsa_mj.provenance import to_jsonable
from dsa_mj.runfolder import FolderLock, atomic_write_json, atomic_write_text
from experiments.common import (
    NOT_EVALUATED,
    ExperimentRun,
    RunInterrupted,
    RunOptions,
    execute_experiment,
    unevaluated_run,
)
from experiments.registry import SUITE, Experiment, Row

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
    """How a job ended: ``run`` (its result; an interrupted one's checks are not evaluated),
    ``error`` (it raised), ``interrupted`` (the signal's name, if one stopped it or kept it from
    starting: then ``started`` says which)."""

    job: Job
    run: ExperimentRun | None = None
    error: str | None = None
    wall_s: float = 0.0
    interrupted: str | None = None
    started: bool = True

    @property
    def status(self) -> str:
        if self.error is not None:
            return f"ERROR {self.error}"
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


def _execute(job: Job, options: RunOptions) -> Outcome:
    """One job, on a worker of the cluster (or in this process for ``--rerun spawn``). An
    interrupt (a signal here; in a worker, the stop this process requests there: no signal
    reaches a dask task's thread) stops its run as it stops ``dsa-mj run``: an interrupted outcome."""
    t0 = time.perf_counter()
    opts = replace(options, seed=job.seed, out=job.out, rerun=job.rerun, quiet=True)
    try:
        return Outcome(job, run=execute_experiment(job.name, opts), wall_s=time.perf_counter() - t0)
    except RunInterrupted as e:  # its result.json is written, marked
        return Outcome(job, run=e.run, interrupted=signal_name(e.signum), wall_s=time.perf_counter() - t0)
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
    """Run the jobs on a local cluster of at most ``workers`` processes (dsa_mj/cluster.py),
    printing a line as each one ends.

    Jobs are handed out one per free worker, so after SIGINT / SIGTERM none starts: this process
    asks each worker to stop (:func:`dsa_mj.interrupts.request_stop`; its run stops at the next
    tick, or at the experiment's next progress line), their outcomes come back interrupted, and
    the jobs not started are outcomes too (``started=False``). A second signal while waiting for
    them cancels them (the cluster's shutdown ends their processes)."""
    def say(s: str) -> None:
        if not options.quiet:
            print(f"[reproduce] {s}", file=sys.stderr, flush=True)

    t_start = time.perf_counter()
    outcomes: list[Outcome] = []

    def done(o: Outcome) -> None:
        outcomes.append(o)
        say(f"{len(outcomes)}/{len(jobs)} {o.job.label}: {o.status} ({o.wall_s:.1f} s, "
            f"{time.perf_counter() - t_start:.0f} s total)")

    stop_signal: int | None = None
    local = [j for j in jobs if j.rerun == "spawn"]  # a live viewer is spawned from this process
    queue = deque(j for j in jobs if j.rerun != "spawn")
    say(f"{len(jobs)} runs in {workers} processes")
    if queue:
        from distributed import as_completed, wait

        n = max(1, min(workers, len(queue)))
        with cluster.open_client(workers=n) as client:
            pending: dict = {}  # future -> job
            try:
                while queue or pending:
                    while queue and len(pending) < n and not interrupt_requested():
                        job = queue.popleft()
                        pending[client.submit(_execute, job, options, key=f"{job.name}-seed{job.seed}",
                                              pure=False)] = job
                    if not pending:
                        break
                    finished, _ = wait(list(pending), return_when="FIRST_COMPLETED")
                    for f in finished:
                        done(_outcome(f, pending.pop(f)))
            except KeyboardInterrupt as e:
                signum = stop_signal = interruption(e)
                say(f"interrupted by {signal_name(signum)}: stopping {len(pending)} run(s) handed to the "
                    f"workers, {len(queue)} not started")
                try:
                    client.run(request_stop, signum)  # in each worker: its run stops, writes its result
                    for f in as_completed(list(pending)):
                        done(_outcome(f, pending.pop(f)))
                except KeyboardInterrupt:  # a second signal: stop now
                    client.cancel(list(pending), force=True)
                    raise
    for j in local:
        if interrupt_requested() or any(o.interrupted for o in outcomes):
            break
        done(_execute(j, options))
    ran = {o.job for o in outcomes}  # (workers send back copies: compared by value)
    stop_signal = stop_signal or requested_signal()
    signal_text = (signal_name(stop_signal) if stop_signal else
                   next((o.interrupted for o in outcomes if o.interrupted), "SIGINT"))
    for j in jobs:  # interrupted before they started
        if j not in ran:
            outcomes.append(Outcome(j, interrupted=signal_text, started=False))
    return outcomes


def _outcome(future, job: Job) -> Outcome:
    """The outcome a finished task returned, or the error that kept it from returning one."""
    if future.status == "finished":
        return future.result()
    e = future.exception()  # the task could not run (its worker died, say)
    return Outcome(job, error=f"{type(e).__name__}: {e}".splitlines()[0])


# -- the report ------------------------------------------------------------------------------

def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, float)):
        return f"{v:.4g}" if math.isfinite(v) else "nan"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def spread(values: list[Any]) -> str:
    """One value as is; several numbers as 'median (min..max)'; several others as a list."""
    if len(values) == 1:
        return _fmt(values[0])
    nums = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(nums) == len(values):
        finite = [v for v in nums if math.isfinite(v)]
        if not finite:
            return "nan"
        tail = f", {len(nums) - len(finite)} nan" if len(finite) < len(nums) else ""
        return f"{_fmt(statistics.median(finite))} ({_fmt(min(finite))}..{_fmt(max(finite))}{tail})"
    return ", ".join(_fmt(v) for v in values)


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


def build_rows(rows: list[tuple[str, Row]], results: dict[str, list[ExperimentRun]],
               problems: dict[str, str]) -> list[dict]:
    """The report's rows: {quantity, paper, experiment, sim, status, passed}, one per ``rows`` entry
    (:func:`report_rows`), then one for each experiment in ``problems`` that declared none.

    results: experiment -> its runs (one per seed); each check feeds the row its id names.
    problems: experiment -> why it has no result ("missing: ..." or "error: ...").
    """
    out = []
    for exp, r in rows:
        row = {"quantity": r.quantity, "paper": r.paper, "experiment": exp}
        if exp in problems:
            out.append({**row, "sim": "-", "status": problems[exp], "passed": None})
            continue
        per_check: dict[str, list[dict]] = {}
        unevaluated = 0  # runs (seeds) whose checks of this row were not evaluated (interrupted)
        for run in results.get(exp, []):
            mine = [c for c, row_id in zip(run.result["checks"], run.rows, strict=True) if row_id == r.id]
            if any(c.get("status") == NOT_EVALUATED for c in mine):  # the run was interrupted
                unevaluated += 1
                continue
            for c in mine:
                per_check.setdefault(c["name"], []).append(c)
        n_runs = len(results.get(exp, []))
        if not per_check and unevaluated:
            out.append({**row, "sim": "-", "status": f"{NOT_EVALUATED} (interrupted)", "passed": None})
            continue
        if not per_check:
            out.append({**row, "sim": "-", "status": f"no matching check in {exp}'s result", "passed": None})
            continue
        sims, failing = [], []
        n_seeds = n_runs - unevaluated
        for name, checks in per_check.items():
            cs = [c for c in checks if c["pass"] is not None]  # None: not evaluated (a lab rig's)
            if not cs:
                sims.append(f"{name}: not evaluated")
                continue
            unit = cs[0]["unit"]
            n_pass = sum(bool(c["pass"]) for c in cs)
            sims.append(f"{name}: {spread([c['sim'] for c in cs])} {unit}"
                        + (f" [{n_pass}/{len(cs)} pass]" if n_seeds > 1 else ""))
            if n_pass < len(cs):
                notes = {c.get("note", "") for c in cs if not c["pass"] and c.get("note")}
                why = "; " + "; ".join(sorted(notes)) if notes else ""
                failing.append(f"{name} (tolerance {cs[0]['tolerance']}, "
                               f"fails on {len(cs) - n_pass}/{len(cs)} seeds{why})")
        status = "pass" if not failing else "differs: " + "; ".join(failing)
        if unevaluated:
            status += f"; {NOT_EVALUATED} on {unevaluated}/{n_runs} seeds (interrupted)"
        out.append({**row, "sim": "<br>".join(sims), "status": status, "passed": not failing})
    with_rows = {exp for exp, _ in rows}
    for exp, why in problems.items():
        if exp not in with_rows:  # no declaration to take its rows from
            out.append({"quantity": exp, "paper": "-", "experiment": exp, "sim": "-", "status": why,
                        "passed": None})
    return out


def _table2(runs: list[ExperimentRun]) -> list[str]:
    """Table 2 beside the paper's, from fast_positioning's runs (one per seed)."""
    results = [run.result for run in runs if run.result.get("status", "complete") == "complete"]
    if not results:
        return []
    lines = ["## Table 2", "", f"Simulated: median (min..max) over {len(results)} seed(s), ms.", "",
             "| quantity | Tr1 paper | Tr1 simulated | Tr2 paper | Tr2 simulated |", "|---|---|---|---|---|"]
    for key in TABLE2_KEYS:
        cells = []
        for tr in ("tr1", "tr2"):
            vals = [r["sim"][tr][key] * 1e3 if r["sim"][tr][key] is not None else math.nan for r in results]
            p = paper.TABLE2[tr].get(key)
            cells += [_fmt(p * 1e3) if p is not None else "-", spread(vals)]
        lines.append(f"| {key.replace('_', ' ')} | " + " | ".join(cells) + " |")
    error_nm = f"~{paper.ERROR_MOTION_M * 1e9:g}"
    speeds = tuple(f"{paper.TABLE2[tr]['max_speed_m_per_s']:g}" for tr in ("tr1", "tr2"))
    extra = (("max_abs_error_motion_m", "nm", 1e9, (error_nm, error_nm)), ("kf_error_motion_m", "um", 1e6,
             ("tens", "tens")), ("max_abs_rel_m", "mm", 1e3, ("< 1", "< 1")),
             ("max_speed_m_per_s", "m/s", 1.0, speeds), ("max_force_N", "N", 1.0, ("", "")))
    for key, unit, scale, paper_cells in extra:
        cells = []
        for tr, p in zip(("tr1", "tr2"), paper_cells, strict=True):
            vals = [r["sim"][tr][key] * scale if r["sim"][tr][key] is not None else math.nan for r in results]
            cells += [p, spread(vals)]
        lines.append(f"| {key} ({unit}) | " + " | ".join(cells) + " |")
    return [*lines, ""]


def write_report(out: Path, rows: list[dict], results: dict[str, list[ExperimentRun]], seeds: list[int],
                 wall_s: float) -> str:
    """Write OUT/report.md (and report.json); return the markdown."""
    lines = ["# dsa-mj: paper vs simulation", "",
             f"Seeds of the dynamic experiments: {', '.join(map(str, seeds))}; "
             f"wall time {wall_s:.0f} s. Simulated values: median (min..max) over the seeds.", "",
             "| quantity | paper | simulated | status |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['quantity']} | {r['paper']} | {r['sim']} | {r['status']} |")
    lines.append("")
    lines += _table2(results.get("fast_positioning", []))
    lines += ["## Figures", ""]
    for name in (n for n in SUITE.names() if n in results):
        for png in sorted((out / name / "figures").glob("*.png")):
            lines.append(f"- {name}: [{png.name}]({png.relative_to(out).as_posix()})")
    lines.append("")
    text = "\n".join(lines)
    with shielded():  # each file is the old one or the new one, never a part
        atomic_write_text(out / "report.md", text)
        atomic_write_json(out / "report.json", to_jsonable({"seeds": seeds, "rows": rows}))
    return text


def reproduce(options: RunOptions, seeds: list[int] | None) -> int:
    """Run every experiment, write OUT/report.md, print the table; 1 if an experiment raised, else 0.
    After SIGINT / SIGTERM the report is written and :class:`dsa_mj.interrupts.Interrupted` raised.

    options: the common run options (out, rerun, seed of the static experiments, ...).
    seeds: seeds of the dynamic experiments (default ``[options.seed]``); duplicates are dropped.
    """
    if options.trajectory is not None:
        raise SystemExit("reproduce runs the paper's trajectories; run a move file with "
                         "`dsa-mj run fast_positioning --trajectory FILE`")
    seeds = list(dict.fromkeys(seeds if seeds else [options.seed]))
    t0 = time.perf_counter()
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out / "reproduce.lock", f"{out} (reproduce)"):
        return _reproduce(options, seeds, out, t0)


def _reproduce(options: RunOptions, seeds: list[int], out: Path, t0: float) -> int:
    experiments, problems = declarations()
    errors = [f"{name}: {why}" for name, why in problems.items() if why.startswith("error")]
    outcomes = run_jobs(plan(options, seeds, experiments), options)
    results: dict[str, list[ExperimentRun]] = {}
    order = {s: i for i, s in enumerate(seeds)}
    for o in sorted(outcomes, key=lambda o: (o.job.name, order.get(o.job.seed, -1))):
        if o.error is not None:
            errors.append(f"{o.job.label}: {o.error}")
            problems.setdefault(o.job.name, f"error: {o.error}")
        elif o.run is not None:
            results.setdefault(o.job.name, []).append(o.run)
        else:  # interrupted before it started, or before its result was written
            results.setdefault(o.job.name, []).append(unevaluated_run(SUITE[o.job.name], o.status))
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
    stopped = next((o.interrupted for o in outcomes if o.interrupted in signal.Signals.__members__), None)
    if stopped is not None:  # the report is written; the command ends as interrupted (130 / 143)
        raise Interrupted(signal.Signals[stopped])
    return 1 if errors else 0
