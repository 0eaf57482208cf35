"""``dsa-mj sweep SPEC.toml``: many runs of one experiment over seeds and rig parameters, on dask.

A task is one experiment run (``experiments.run.run_experiment``) with a task's rig parameters,
the rig its controllers are designed from and a seed, without a recording unless the spec asks
(dsa_mj/sweep/spec.py). Tasks run on dask.distributed workers (dsa_mj/sweep/cluster.py): a local cluster
of process workers by default, or a running scheduler. Each finished task's row goes to its own
parquet part at once (dsa_mj/sweep/store.py), so rerunning the same command runs only the missing
tasks, and a killed sweep loses at most the tasks in flight. At the end the parts are consolidated
into ``DIR/results.parquet`` and the report is written (dsa_mj/sweep/report.py). A task draws no
figures (``RunOptions.figures``: a sweep never looks at them; every value is the same).

SIGINT / SIGTERM (dsa_mj/runtime/interrupts.py, as for every ``dsa-mj`` command): no further task is handed
out (each worker has one running and one waiting), the workers are asked to stop their runs
(dsa_mj/sweep/cluster.py: :func:`~dsa_mj.sweep.cluster.run_tasks`), the tasks handed out come back stopped or
unstarted (status "interrupted": not stored, so the rerun runs them) or finished (stored), then the
command ends with 130 / 143. The local workers block both signals, so a Ctrl-C on the terminal, or
a SIGTERM to the whole process group, reaches only the sweep, also while they start.

A row: ``task_id``, ``experiment``, ``seed``, ``smoke``, ``design``, ``controller`` (``--controller``'s
module or file and NAME; None: the paper's), one column per swept key (named
as in the spec), ``status`` ("ok" / "failed" / "stopped": a loop run stopped early, its checks not
evaluated), ``error``, ``wall_s`` (the task's time in its
worker), ``worker``, then the experiment's ``sim`` figures flattened with dots
(``tr1.settling_10nm_s``, SI units), one ``check.<name>`` column (pass: true/false) per check and
one ``row.<id>`` column per report row the checks feed (all of its checks pass: what a claim selects).
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dsa_mj.runtime.files import atomic_write_text
from dsa_mj.runtime.interrupts import (
    Interrupted,
    interrupt_behind,
    interrupt_requested,
    interruption,
    signal_name,
)
from dsa_mj.runtime.progress import Progress
from dsa_mj.sweep import cluster
from dsa_mj.sweep import store as sweep_store
from dsa_mj.sweep.spec import SweepSpec, Task, load_spec, with_controller

#: where a sweep's results go without --out: runs/sweeps/<spec file's stem>
DEFAULT_ROOT = Path("runs") / "sweeps"
#: the status of a task whose run the sweep's stop ended: it is not done, never stored
INTERRUPTED = "interrupted"
#: the status of a task whose experiment stopped early (a loop run hit an end stop, tripped, ...):
#: stored, counted with the failed tasks (it meets no claim), its error the stop's line
STOPPED = "stopped"


def execute_task(task: Task, keep_dir: str | None = None) -> dict[str, Any]:
    """Run one task (in a worker) and return its row, without figures. A failing run is a row with
    status "failed" and its error; a run that the sweep's stop ended (SIGINT / SIGTERM here, or in a
    worker the request of :func:`dsa_mj.runtime.interrupts.request_stop`) one with status
    :data:`INTERRUPTED`; nothing raises. keep_dir: keep the run folder (with a recording) there,
    under the task's id; None: a temporary folder, deleted."""
    from dsa_mj.sweep.store import row_columns, sim_columns
    from experiments.common import RunOptions
    from experiments.run import ExperimentStopped, run_experiment

    t0 = time.perf_counter()
    row = task_row(task, worker=f"{socket.gethostname()}:{os.getpid()}")
    with tempfile.TemporaryDirectory(prefix="dsa-mj-task-") as tmp:
        out = Path(keep_dir) / task.task_id if keep_dir else Path(tmp)
        options = RunOptions(seed=task.seed, smoke=task.smoke, out=out, rerun="save" if keep_dir else "off",
                             quiet=True, figures=False, controller=task.controller)
        try:
            result = run_experiment(task.experiment, options, params=task.rig, design_params=task.design_rig,
                                    controller_params=dict(task.controller_params))
        except ExperimentStopped as e:  # a loop run stopped early: stored as such, its checks not evaluated
            row["status"] = STOPPED
            row["error"] = str(e).splitlines()[0]
        except (Exception, KeyboardInterrupt, SystemExit) as e:  # recorded; the sweep goes on
            cause = None if isinstance(e, SystemExit) else interrupt_behind(e)  # (numba: a SystemError)
            if cause is not None:  # not done: the rerun runs it
                row["status"] = INTERRUPTED
                row["error"] = f"interrupted by {signal_name(interruption(cause))}"
            else:
                row["error"] = (f"{type(e).__name__}: {e}".splitlines() or [""])[0]
        else:
            row["status"] = "ok"
            row.update(sim_columns(result["sim"]))
            row.update({f"check.{c['name']}": bool(c["pass"]) for c in result["checks"]})
            row.update(row_columns(result["checks"]))
    row["wall_s"] = time.perf_counter() - t0
    return row


def task_row(task: Task, error: str | None = None, worker: str | None = None) -> dict[str, Any]:
    """The columns every row of a task has, before its figures and checks: a failed row's (status
    "failed"; ``execute_task`` sets "ok", ``wall_s`` and the rest once the run is done)."""
    return {"task_id": task.task_id, "experiment": task.experiment, "seed": task.seed, "smoke": task.smoke,
            "design": task.design, "controller": task.controller, **dict(task.values), "status": "failed",
            "error": error, "wall_s": None,
            "worker": worker}


def failed_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a task that could not run at all (its worker died, ...): no worker to name."""
    return task_row(task, error=error)


def execute_all(client, tasks: list[Task], out: Path, keep_dir: str | None = None,
                progress: Progress | None = None, rows: list | None = None) -> list[dict[str, Any]]:
    """Run the tasks on the client's cluster, storing each row as it arrives; return the rows
    (appended to ``rows`` as they arrive, if given). progress: a line per task (with the ETA) and
    the count (a bar on a terminal).

    The workers get one task each and one more waiting (:func:`dsa_mj.sweep.cluster.run_tasks`). After
    SIGINT / SIGTERM no further task is handed out and the workers' runs are asked to stop; the
    tasks handed out are stored if they finished, not if the stop ended them or kept them from
    starting (nor if they came back without a row meanwhile); then :class:`Interrupted` is raised
    (the stored rows are in ``rows``). A second signal raises at once."""
    rows = [] if rows is None else rows
    t0 = time.perf_counter()
    ended = 0

    def line(text: str) -> None:
        if progress is not None:
            progress.line(text)

    def done(task: Task, row: dict[str, Any] | None, error: str | None) -> None:
        nonlocal ended
        ended += 1
        lost = row is None and interrupt_requested()  # e.g. cancelled by the stop: not done either
        row = row if row is not None else failed_row(task, error or "no result")
        wall = f" ({row['wall_s']:.1f} s)" if row.get("wall_s") is not None else ""
        if row["status"] == INTERRUPTED or lost:
            line(f"{ended}/{len(tasks)} {task.label()}: stopped, not stored{wall}: {row['error'] or error}")
        else:
            sweep_store.write_row(out, row)
            rows.append(row)
            why = f": {row['error'][:100]}" if row["status"] != "ok" else ""
            elapsed = time.perf_counter() - t0
            eta = elapsed / ended * (len(tasks) - ended)
            line(f"{ended}/{len(tasks)} {task.label()}: {row['status']}{wall}{why}; "
                 f"{elapsed:.0f} s, ETA {eta:.0f} s")
        if progress is not None:
            progress.update(1)

    def stopping(signum: int, running: int, queued: int) -> None:
        line(f"interrupted by {signal_name(signum)}: stopping {running} task(s) handed to the workers, "
             f"{queued} not started")

    signum = cluster.run_tasks(client, execute_task, tasks, lambda t: f"{t.experiment}-{t.task_id}", done,
                               keep_dir, ahead=1, on_stop=stopping)
    if signum is not None:
        raise Interrupted(signum)
    return rows


def plan(spec: SweepSpec, out: Path, retry_failed: bool = False) -> tuple[list[Task], list[Task]]:
    """(all tasks, those to run now): a task stored earlier is not run again (nor a failed one,
    unless ``retry_failed``)."""
    tasks = spec.tasks()
    stored = sweep_store.read_rows(out)
    todo = [t for t in tasks if t.task_id not in stored
            or (retry_failed and stored[t.task_id].get("status") != "ok")]
    return tasks, todo


def run_sweep(spec_path: Path, out: Path | None = None, workers: int | None = None,
              scheduler: str | None = None, retry_failed: bool = False, report: bool = True,
              controller: str | None = None) -> int:
    """The ``dsa-mj sweep`` command; returns the exit code: 0, or 1 if a task failed. A bad spec
    raises ConfigError before anything runs, a ``controller`` (``--controller``: yours in every
    task, dsa_mj/sweep/spec.py ``with_controller``) that cannot run a ControllerError. After SIGINT /
    SIGTERM (also while the cluster starts) it says what is stored and raises the interrupt
    (``dsa-mj`` exits 130 / 143)."""
    def say(s: str) -> None:
        print(f"sweep: {s}", file=sys.stderr, flush=True)

    spec = load_spec(spec_path)
    if controller is not None:
        spec = with_controller(spec, controller)
    out = Path(out) if out else DEFAULT_ROOT / Path(spec_path).stem
    tasks, todo = plan(spec, out, retry_failed)  # validates every task's rig before anything runs
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "spec.toml", spec.text)
    t0 = time.perf_counter()
    ran: list[dict[str, Any]] = []
    try:
        say(f"{len(tasks)} tasks: {len(tasks) - len(todo)} done earlier, {len(todo)} run now -> {out}")
        if todo:
            preload = ("dsa_mj.sweep.run", "dsa_mj.loop.compiled", f"experiments.{spec.experiment}")
            with cluster.open_client(workers=workers, scheduler=scheduler, preload=preload) as client:
                n = cluster.n_workers(client)
                say(f"{n} worker{'s' * (n != 1)} ({scheduler or 'local processes'})")
                with Progress(len(todo), "tasks", name="sweep", label="", decimals=0,
                              plain_every=len(todo)) as progress:
                    keep = str((out / "runs").resolve()) if spec.record else None
                    execute_all(client, todo, out, keep_dir=keep, progress=progress, rows=ran)
        table = sweep_store.consolidate(out)
        rows = sweep_store.read_table(out, [t.task_id for t in tasks])
        if report:
            from dsa_mj.sweep.report import write_report

            write_report(out, spec, rows)
    except KeyboardInterrupt as e:
        rest = (f"run the other {len(todo) - len(ran)}" if len(ran) < len(todo) else
                "write the results table and the report")
        say(f"interrupted by {signal_name(interruption(e))}: {len(ran)} of {len(todo)} tasks ran and are "
            f"stored in {out}; rerun the same command to {rest}")
        raise
    except cluster.EngineError as e:
        say(str(e))
        return 2
    status = rows.column("status").to_pylist() if rows.num_rows else []
    n_failed = sum(s != "ok" for s in status)
    wall = time.perf_counter() - t0
    say(f"{len(tasks)} tasks, {len(ran)} run now in {wall:.1f} s: {len(status) - n_failed} ok, "
        f"{n_failed} failed; {out / sweep_store.TABLE} ({table.num_rows} rows)"
        + (f", {out / 'report.md'}" if report else ""))
    return 1 if n_failed else 0
