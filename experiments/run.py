"""Running one experiment and the result-file contract (docs/design.md §5): the run folder, result.json,
the table of checks, interrupts.

:func:`run_experiment` makes the run folder ``OUT/NAME/`` (atomically, dsa_mj/runtime/runfolder.py),
builds the run context (experiments/common.py), calls the experiment's ``run``, writes
``result.json`` and prints the checks. ``dsa-mj run`` and ``reproduce`` (dsa_mj/cli) and a sweep's
tasks (dsa_mj/sweep/run.py) run experiments through it.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from dsa_mj.design.params import DesignParams
from dsa_mj.params import RigConfig, RigParams, load_rig_config
from dsa_mj.runtime.files import write_failure
from dsa_mj.runtime.interrupts import (
    Interrupted,
    check_interrupt,
    interrupt_behind,
    interruption,
    requested_signal,
    shielded,
    signal_name,
)
from dsa_mj.runtime.provenance import to_jsonable, versions
from dsa_mj.runtime.runfolder import RunFolder, RunFolderError
from dsa_mj.runtime.usererrors import is_user_error
from experiments.common import (
    COMPLETE,
    DESIGN_FROM_ARGUMENT,
    DESIGN_FROM_RIG,
    FAIL,
    INTERRUPTED,
    NOT_EVALUATED,
    PASS,
    STOPPED,
    CommandOptions,
    Result,
    RunContext,
    RunOptions,
    RunStopped,
)
from experiments.learn_options import MoveOptions
from experiments.registry import SUITE, Experiment
from experiments.user_controller import UserController, probe, refuse_unless_taken
from experiments.user_controller import load as load_controller

if TYPE_CHECKING:
    from collections.abc import Iterator, Mapping

    from dsa_mj.loop.feedforward import Feedforward

Options = TypeVar("Options", bound=CommandOptions)

#: the name an unfinished, interrupted run is kept under: OUT/NAME.interrupted
INTERRUPTED_SUFFIX = "interrupted"
#: ... and a run whose loop stopped early (an end stop, a trip, a rig fault): OUT/NAME.stopped
STOPPED_SUFFIX = "stopped"
#: the exit code of a command whose run stopped early (0 done, 2 a user error, 130 / 143 interrupted)
EXIT_STOPPED = 1


@dataclass(frozen=True)
class ExperimentRun:
    """One finished run: ``result`` is what result.json holds; ``rows`` the report row id of each
    of its checks, in the order of ``result["checks"]``."""

    result: dict[str, Any]
    rows: tuple[str | None, ...]


class RunInterrupted(Interrupted):
    """SIGINT / SIGTERM ended an experiment; its result (marked "interrupted") is written.

    run: the :class:`ExperimentRun` (result.json's content); folder: where the unfinished run
    was kept (``OUT/NAME.interrupted``; ``OUT/NAME`` still holds the previous complete run)."""

    def __init__(self, signum: int, run: ExperimentRun, folder: Path):
        super().__init__(signum)
        self.run = run
        self.folder = folder


class ExperimentStopped(RuntimeError):
    """A loop run of the experiment stopped early (experiments.common.RunStopped); its result,
    marked "stopped", is written. The message is the one line the command prints (exit code 1).

    run: the :class:`ExperimentRun` (result.json's content); folder: where the unfinished run was
    kept (``OUT/NAME.stopped``; ``OUT/NAME`` still holds the previous complete run)."""

    def __init__(self, message: str, run: ExperimentRun, folder: Path):
        super().__init__(message)
        self.run = run
        self.folder = folder


def unevaluated_checks(experiment: Experiment, note: str = "") -> list[dict[str, Any]]:
    """One check per declared report row, not evaluated (``pass`` null): the checks of a run that
    an interrupt or a stopped loop run ended before the experiment could evaluate its own."""
    return [{"row": row.id, "name": row.quantity, "paper": row.paper, "sim": None, "unit": "",
             "tolerance": "", "pass": None, "status": NOT_EVALUATED, **({"note": note} if note else {})}
            for row in experiment.rows]


def unevaluated_run(experiment: Experiment, why: str) -> ExperimentRun:
    """A run that never gave a result (e.g. interrupted before it started: reproduce's report)."""
    checks = unevaluated_checks(experiment, why)
    result = {"experiment": experiment.name, "status": INTERRUPTED, "sim": {}, "checks": checks}
    return ExperimentRun(result=result, rows=tuple(r.id for r in experiment.rows))


def run_provenance(rig: RigConfig, design_rig: RigConfig) -> dict[str, Any]:
    """What result.json (``provenance``) and the recording record of a run's parameters: the rig's
    config file (path and sha256; None for the defaults of models/dsa.xml, whose path and hash
    are there too), every rig parameter (``rig``), the paper's design constants (``design``),
    and the config and every parameter the controllers were designed from (``design_config_path``,
    ``design_config_sha256``, ``design_rig``)."""
    out = rig.provenance(DesignParams())
    out["design_config_path"] = None if design_rig.path is None else str(design_rig.path)
    out["design_config_sha256"] = design_rig.sha256
    out["design_rig"] = design_rig.params.to_dict()
    return out


def run_experiment(name: str, options: RunOptions, params: RigParams | None = None,
                   design_params: RigParams | None = None,
                   controller_params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run one experiment and write ``OUT/NAME/result.json``; return the result dict.

    params: the rig's parameters (default: ``options.config`` over models/dsa.xml).
    design_params: what the controllers are designed from (default: ``options.design_config``
    if given, else ``params`` itself).
    controller_params: with ``options.controller``, the parameters its factory gets (default: the
    ``[controller]`` table of ``options.config``).
    With ``options.rerun == "web"`` (and no viewer given in ``options.web_url``) the run streams to
    a web viewer served here while it goes on (:func:`live_viewer`).
    """
    with live_viewer(options, Path(options.out) / name) as options:
        return execute_experiment(name, options, params, design_params, controller_params).result


def prepare_controller(options: RunOptions, params: Mapping[str, Any] | None = None) -> UserController | None:
    """``options.controller`` loaded and probed on the design of ``options``' rig (what a run does
    before it starts), for a command that hands runs to other processes (``reproduce``, ``sweep``)
    to refuse it in one line first; None without one. params: its factory's (default: the
    ``[controller]`` table of ``options.config``)."""
    if options.controller is None:
        return None
    from dsa_mj.design import DesignError, make_design

    rig = load_rig_config(options.config)
    user = load_controller(options.controller, rig.controller if params is None else params)
    design_rig = rig if options.design_config is None else load_rig_config(options.design_config)
    try:
        design = make_design(params=design_rig.params)
    except DesignError as e:
        raise DesignError(f"{design_rig.path or 'models/dsa.xml'}: {e}") from None
    probe(user, design)
    return user


def checked_feedforward(options: RunOptions, experiment: Experiment) -> Feedforward:
    """``--feedforward FILE`` loaded, refused in one line (ConfigError) when it cannot apply: a bad
    file, another sampling rate than the rig's, or no run of ``experiment`` it was learned for."""
    from dsa_mj.loop.feedforward import FeedforwardError, load_feedforward
    from dsa_mj.params import ConfigError

    rig = load_rig_config(options.config)
    try:
        ff = load_feedforward(options.feedforward)
        ff.table(rig.params.fs_hz, 0)  # the sampling rate
    except FeedforwardError as e:
        raise ConfigError(f"--feedforward: {e}") from None
    runs = (*experiment.runs, *((experiment.trajectory_run,) if options.trajectory is not None else ()))
    if isinstance(options, MoveOptions):  # learn, repeat: their trials run the move's run
        runs = (options.run_name,)
    if ff.about.get("run") not in runs:
        raise ConfigError(f"--feedforward: {options.feedforward} was learned for the run "
                          f"{ff.about.get('run')!r}; {experiment.name} runs {', '.join(runs) or 'no move'}")
    return ff


def run_command(name: str, options: RunOptions) -> int:
    """``dsa-mj run NAME`` (and ``python -m experiments.NAME``): :func:`run_experiment`; the exit
    code, 0, or :data:`EXIT_STOPPED` for a run whose loop stopped early (its line printed)."""
    try:
        run_experiment(name, options)
    except ExperimentStopped:
        return EXIT_STOPPED
    return 0


@contextlib.contextmanager
def live_viewer(options: Options, saved: Path) -> Iterator[Options]:
    """``--rerun web``: serve a web viewer for the run(s) within (URL printed on stderr), and yield the
    options naming it (``web_url``); stopped after them, or kept up until Ctrl-C with
    ``keep_serving``. saved: where the recordings go (named in the last line). Other modes, or a
    viewer already named: the options as they are. ``options``: a run's, or any command's
    :class:`experiments.common.CommandOptions` (``dsa-mj calibrate``'s); port and host: the viewer's
    defaults unless given."""
    if options.rerun != "web" or options.web_url:
        yield options
        return
    from dsa_mj.record import LiveViewer

    where = {k: v for k, v in (("port", options.web_port), ("host", options.web_host)) if v is not None}
    with LiveViewer(**where, keep_serving=options.keep_serving, saved=saved) as live:
        yield replace(options, web_url=live.grpc_url)


def execute_experiment(name: str, options: RunOptions, params: RigParams | None = None,
                       design_params: RigParams | None = None,
                       controller_params: Mapping[str, Any] | None = None) -> ExperimentRun:
    """:func:`run_experiment`, returning the report row of each check too.

    The run writes into a staging folder beside ``OUT/NAME`` (dsa_mj/runtime/runfolder.py: locked, so a
    second run into the same folder is refused in one line) and replaces ``OUT/NAME`` only when
    it is complete: result.json written atomically after the recording is closed. A run that
    fails leaves the previous complete run in place. A loop run that stops early (RunStopped: an
    end stop, a trip, a rig fault during the experiment) ends the experiment like an interrupt:
    result.json "stopped" with each stop message, the checks not evaluated, the run kept as
    ``OUT/NAME.stopped``, and :class:`ExperimentStopped` raised. SIGINT / SIGTERM: the run in progress stops,
    no further run starts, result.json says which runs were interrupted and marks every check
    "not evaluated"; the unfinished run is kept as ``OUT/NAME.interrupted`` (``OUT/NAME`` keeps
    the previous complete run) and :class:`RunInterrupted` is raised.

    Refused in one line before anything is sent: a lab rig without ``--arm``
    (:meth:`experiments.rigs.RigOptions.require_arm`), and with ``--controller`` an experiment that
    takes none, or a controller that cannot be loaded, lacks a member the loop needs or fails its
    probe (experiments/user_controller.py; the probe runs once the design is made, before the
    experiment starts).
    """
    if name not in SUITE:
        raise SystemExit(f"unknown experiment '{name}'; choose one of: {', '.join(SUITE.names())}")
    rig = RigConfig(params) if params is not None else load_rig_config(options.config)  # bad input first
    if design_params is not None:
        design_rig, design = RigConfig(design_params), DESIGN_FROM_ARGUMENT
    elif options.design_config is not None:
        design_rig, design = load_rig_config(options.design_config), str(options.design_config)
    else:
        design_rig, design = rig, DESIGN_FROM_RIG
    provenance = run_provenance(rig, design_rig)
    experiment = SUITE[name]
    options.require_arm(name)
    user: UserController | None = None
    if options.controller is not None:
        refuse_unless_taken(experiment, options.controller)
        user = load_controller(options.controller, rig.controller if controller_params is None
                               else controller_params)
        provenance["controller"] = user.provenance()
    if options.trajectory is not None and experiment.trajectory_run is None:
        takers = ", ".join(e.name for e in SUITE if e.trajectory_run is not None)
        raise SystemExit(f"{name} takes no move file (--trajectory); these do: {takers}")
    if options.learn and not experiment.takes_learn:
        takers = ", ".join(e.name for e in SUITE if e.takes_learn)
        raise SystemExit(f"{name} takes no --learn; these do: {takers} (dsa-mj learn MOVE learns one move)")
    feedforward = None
    if options.feedforward is not None:
        feedforward = checked_feedforward(options, experiment)
        provenance["feedforward"] = {"file": str(options.feedforward), **feedforward.about}
    module = importlib.import_module(experiment.module)
    check_interrupt()  # nothing starts after an interrupt (reproduce's next job)
    with RunFolder(options.out, name) as folder:
        figures = folder.path / "figures"
        if options.figures:
            folder.mkdir("figures")
        ctx = RunContext(experiment=experiment, options=options, params=rig.params,
                         design_params=design_rig.params, folder=folder.path, figures=figures, design=design,
                         provenance=provenance, user_controller=user, feedforward=feedforward)
        t0 = time.perf_counter()
        result: Result | None = None
        signum: int | None = None
        stopped: RunStopped | None = None
        try:
            if user is not None:  # before anything moves: a controller that cannot run is refused
                probe(user, ctx.make_design())
            result = module.run(ctx)
        except RunStopped as e:  # a loop run stopped early: every tick up to the stop is kept
            stopped = e
        except BaseException as e:  # SIGINT / SIGTERM (dsa_mj/runtime/interrupts.py), or a bare Ctrl-C
            cause = None if isinstance(e, SystemExit) else interrupt_behind(e)
            if cause is None and write_failure(e) is not None:  # a full disk: one line, what is written stays
                raise RunFolderError(f"cannot write the run {folder.target}: {write_failure(e)}; what was "
                                     f"written is in {folder.path}; {folder.target} is unchanged") from None
            if cause is None:  # an error: the previous complete run stays, this one stays partial ...
                if isinstance(e, SystemExit) or is_user_error(e):
                    folder.discard()  # ... unless the input was refused: then nothing is worth keeping
                raise
            signum = interruption(cause)
        wall = time.perf_counter() - t0
        with shielded():  # a signal from here on must not cut the result or the commit short
            if signum is None:
                signum = requested_signal()  # caught on the way (e.g. by the loop): not complete either
            out = _result_json(ctx, result, signum, wall)
            rows = (tuple(c.row for c in result.checks) if result is not None
                    else tuple(r.id for r in experiment.rows))
            run = ExperimentRun(result=out, rows=rows)
            folder.write_json("result.json", out)
            never = f"this run never replaced {folder.target}, which holds the previous complete run"
            if signum is not None:
                kept = folder.set_aside(INTERRUPTED_SUFFIX, f"interrupted by {signal_name(signum)}: {never}")
            elif stopped is not None:
                kept = folder.set_aside(STOPPED_SUFFIX, f"{stopped}: {never}")
            else:
                folder.commit()
    if stopped is not None and signum is None:
        line = (f"[{name}] {stopped} (checks not evaluated): the measurements made are in {kept}; "
                f"{folder.target} is unchanged")
        if not options.quiet:
            print(line, file=sys.stderr, flush=True)
        raise ExperimentStopped(line, run, kept)
    if signum is not None:
        if not options.quiet:
            during = ", ".join(r for r, st in out["runs"].items() if st == INTERRUPTED) or "the run"
            print(f"[{name}] interrupted by {signal_name(signum)} during {during}: the unfinished run is in "
                  f"{kept} (checks not evaluated); {folder.target} is unchanged", file=sys.stderr, flush=True)
        raise RunInterrupted(signum, run, kept)
    if not options.quiet:
        reference = "target" if experiment.study else "paper"
        print(format_checks(name, out["checks"], out["controller"], reference))
        summary = getattr(module, "terminal_summary", None)  # its own closing lines (fastest_move)
        if summary is not None:
            print("\n".join(summary(out, folder.target)))
        print(f"wrote {folder.target / 'result.json'} ({wall:.1f} s)")
    return run


def _result_json(ctx: RunContext, result: Result | None, signum: int | None, wall_s: float) -> dict[str, Any]:
    """result.json's content (docs/design.md §5): a complete run's checks pass or fail; an
    interrupted or stopped run's (its own if it got that far, else one per declared report row) are
    not evaluated (``pass`` null); ``interrupted`` names the signal and the runs it stopped, and
    ``stopped`` why each run that stopped early stopped (the loop's message)."""
    experiment = ctx.experiment
    runs = dict(ctx.run_status)
    stopped = bool(ctx.stop_messages) and signum is None
    if signum is not None or stopped:
        for r in ctx.runs:
            runs.setdefault(r, "not started")
        if not ctx.runs and not runs:
            runs[experiment.name] = INTERRUPTED
        for r, status in runs.items():
            if status == "running":
                runs[r] = INTERRUPTED
    checks = [c.to_dict() for c in result.checks] if result is not None else unevaluated_checks(experiment)
    for c in checks:
        if signum is None and not stopped:  # pass None: not measurable here (e.g. ground truth on a lab rig)
            c["status"] = NOT_EVALUATED if c["pass"] is None else PASS if c["pass"] else FAIL
        else:
            c["pass"], c["status"] = None, NOT_EVALUATED
    out: dict[str, Any] = {
        "experiment": experiment.name,
        "paper": experiment.paper,
        "description": experiment.description,
        "seed": ctx.seed,
        "smoke": ctx.smoke,
        "design": ctx.design,
        "controller": None if ctx.user_controller is None else ctx.user_controller.label,
        "status": INTERRUPTED if signum is not None else STOPPED if stopped else COMPLETE,
        "versions": versions(),
        "wall_time_s": wall_s,
        "runs": runs,
        "sim": result.sim if result is not None else {},
        "checks": checks,
        "notes": result.notes if result is not None else [],
        "provenance": ctx.provenance,
    }
    if signum is not None:
        out["interrupted"] = {"signal": signal_name(signum),
                              "runs": [r for r, status in runs.items() if status == INTERRUPTED]}
        out["notes"] = [*out["notes"], f"interrupted by {signal_name(signum)}: the checks were not evaluated"]
    if ctx.stop_messages:  # why each run that stopped early stopped, in the loop's words
        out["stopped"] = dict(ctx.stop_messages)
    if stopped:
        out["notes"] = [*out["notes"], "a run stopped before its end: the checks were not evaluated"]
    return to_jsonable(out)


def format_checks(name: str, checks: list[dict[str, Any]], controller: str | None = None,
                  reference: str = "paper") -> str:
    """A plain-text table of checks, values in the units people read (:func:`dsa_mj.units.reading`:
    "25.8 nm", "571 ms", "97.0 %"; result.json keeps SI). ``controller``: the ``--controller`` the
    run used, named in the title (None: the paper's). reference: the title of the column the checks
    compare with: "paper", or "target" for a study's own targets (``Experiment.study``)."""
    from dsa_mj.units import reading

    rows = [("check", reference, "simulated", "tolerance", "pass")]
    for c in checks:
        kind = c.get("kind")
        verdict = "not evaluated" if c["pass"] is None else "PASS" if c["pass"] else "FAIL"
        rows.append((c["name"], reading(c["paper"], c["unit"], kind), reading(c["sim"], c["unit"], kind),
                     c["tolerance"], verdict))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"== {name} ==" if controller is None else f"== {name}, controller {controller} =="]
    for r in rows:
        lines.append("  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines)

