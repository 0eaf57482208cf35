"""The run layer and the result-file contract shared by every experiment (DESIGN section 5).

An experiment module ``experiments/<name>.py`` declares itself once, at its top, with
``SUITE.add(Experiment(...))`` (experiments/registry.py: name, paper figure, runs, report rows, ...),
defines

    def run(ctx: RunContext) -> Result   # the work; figures go to ctx.figures if ctx.draws_figures

and, before its imports, ``if __name__ == "__main__": main_for("<name>")`` (``python -m
experiments.<name>`` then imports the module under dsa-mj run's guard). ``run_experiment`` makes
the run folder ``OUT/NAME/``, calls ``run``, writes ``result.json`` and prints the checks.

The run context builds what an experiment needs: the plant from ``ctx.params`` (the rig), the
controllers' design from ``ctx.design_params`` (the rig's own parameters unless
``--design-config`` says otherwise: model mismatch), the closed loop (``ctx.simulate``) and the
recording (``ctx.recorder``, with the experiment's runs and the rig's sampling rate).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dsa_mj.cli.options import (
    DEFAULT_WEB_HOST,
    DEFAULT_WEB_PORT,
    OneLineParser,
    add_web_arguments,
    config_file,
    output_folder,
    parse_rig_address,
    positive_seconds,
    rig_address,
    seed,
    web_settings,
)
from dsa_mj.params import DesignParams, RigConfig, RigParams, load_rig_config
from dsa_mj.runtime.interrupts import (
    Interrupted,
    check_interrupt,
    interrupt_behind,
    interrupt_requested,
    interruption,
    requested_signal,
    shielded,
    signal_name,
)
from dsa_mj.runtime.provenance import to_jsonable, versions
from dsa_mj.runtime.runfolder import RunFolder
from dsa_mj.runtime.usererrors import is_user_error
from experiments.registry import SUITE, Experiment

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from dsa_mj.design import Design
    from dsa_mj.loop import LoopResult
    from dsa_mj.record import Recorder, RunRecorder
    from dsa_mj.runtime.progress import Progress
    from dsa_mj.sim.plant import Plant
    from dsa_mj.trajectory.moves import Trajectory

#: carriage position for the measurements at rest, m: the middle of the paper's 100 mm travel
MID_TRAVEL_M = 0.05

#: result.json's ``design`` entry when the controllers are designed from the rig's own parameters
DESIGN_FROM_RIG = "rig"
#: ... and when ``run_experiment`` was given ``design_params`` in memory
DESIGN_FROM_ARGUMENT = "custom"


@dataclass
class RunOptions:
    """Command-line options common to every experiment."""

    seed: int = 0
    smoke: bool = False
    out: Path = Path("runs")
    rerun: str = "save"  # off | save | spawn | web
    config: Path | None = None
    rig: str | None = None  # HOST:PORT of a lab rig (hardware mode) or None for the simulation
    arm: bool = False
    rig_timeout_s: float = 0.05  # link-loss timeout of the lab-rig driver; a lock-step emulator needs more
    quiet: bool = False
    design_config: Path | None = None  # design the controllers from this rig file instead of the rig's own
    web_port: int = DEFAULT_WEB_PORT  # --rerun web: the viewer page's port (its data on the next one)
    web_host: str = DEFAULT_WEB_HOST  # --rerun web: bind address (0.0.0.0: every interface)
    keep_serving: bool = False  # --rerun web: keep the viewer up after the run until Ctrl-C
    web_url: str | None = None  # --rerun web: the running viewer's gRPC proxy (set by run_experiment)
    trajectory: Path | None = None  # a move file (dsa_mj.trajectory.optimal): adds the trajectory_run
    #: draw the experiment's matplotlib figures into OUT/NAME/figures (``run``, ``reproduce``). False:
    #: none is drawn and there is no figures/ folder; result.json and the recording are the same
    #: (a sweep's tasks: a sweep never looks at them, and they take three quarters of a full
    #: fast_positioning run, 94 % of its smoke run)
    figures: bool = True


@dataclass
class RunContext:
    """What an experiment's ``run`` gets: its declaration, the options, the rig's parameters and
    those its controllers are designed from, its folders, and the builders of plant, design, loop
    and recording.

    params: the rig's parameters (models/dsa.xml, ``--config``): the plant is built from them.
    design_params: what the controllers are designed from (``--design-config``; by default the
        very same ``params``). design: where they came from, as result.json records it ("rig",
        the design config's path, or "custom").
    folder: where the run writes (the staging folder of dsa_mj/runtime/runfolder.py: it becomes
        ``OUT/NAME`` once the run is complete). figures: where its figures go (FOLDER/figures, made
        only if :attr:`draws_figures`). provenance: what result.json and the recording
        record of the parameters (:func:`run_provenance`).
    run_status: how each loop run ended so far, {run: "completed" | a stop reason |
        "interrupted"} (:meth:`simulate` fills it; result.json's ``runs``).
    """

    experiment: Experiment
    options: RunOptions
    params: RigParams
    design_params: RigParams
    folder: Path
    figures: Path
    design: str = DESIGN_FROM_RIG
    bar: Progress | None = field(default=None, repr=False)  #: the progress bar of the loop running now
    provenance: dict[str, Any] = field(default_factory=dict)
    run_status: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.experiment.name

    @property
    def paper(self) -> str:
        return self.experiment.paper

    @property
    def description(self) -> str:
        return self.experiment.description

    @property
    def runs(self) -> tuple[str, ...]:
        """The runs of this run's recording: the declared ``runs``, then the declared
        ``trajectory_run`` if a move file is given (``--trajectory``)."""
        extra = (self.experiment.trajectory_run,) if self.options.trajectory is not None else ()
        return (*self.experiment.runs, *extra)

    @property
    def seed(self) -> int:
        return self.options.seed

    @property
    def draws_figures(self) -> bool:
        """Draw the matplotlib figures (``RunOptions.figures``)? An experiment draws each one only
        if so, and computes nothing that result.json or the recording holds in its figures' code."""
        return self.options.figures

    @property
    def smoke(self) -> bool:
        return self.options.smoke

    def recorder(self, **metadata: Any) -> Recorder:
        """The run's rerun recording (``--rerun off|save|spawn``) as a context manager:
        ``with ctx.recorder() as rec: ...`` leaves FOLDER/recording.rrd even if the run fails.

        It holds the runs :attr:`runs` (``rec.run(name)``), ticks at the rig's sampling
        rate, and logs the rig's parameters, where the design came from and ``metadata``. Its
        layout is the one the declaration names (``experiment.blueprint``).
        """
        from dsa_mj.record import Recorder

        info: dict[str, Any] = {"rig": self.params.to_dict(), "design": self.design}
        if self.design_params != self.params:
            info["design_rig"] = self.design_params.to_dict()
        if self.provenance:  # where the parameters came from (paths, hashes), as result.json has it
            info["provenance"] = self.provenance
        return Recorder(self.folder, self.options.rerun, experiment=self.name, paper_figure=self.paper,
                        description=self.description, metadata={**info, **metadata}, seed=self.seed,
                        runs=self.runs, blueprint=self.experiment.blueprint, fs=self.params.fs_hz,
                        versions=versions(), web_url=self.options.web_url)

    def make_design(self) -> Design:
        """The controllers' design (Sec. 4), from ``design_params``. Parameters no design can be made
        from (e.g. a fine loop that decoupling makes unstable) are a DesignError (a ConfigError): one
        line, after the file they came from."""
        from dsa_mj.design import DesignError, make_design

        try:
            return make_design(params=self.design_params)
        except DesignError as e:
            source = {DESIGN_FROM_RIG: str(self.options.config or "models/dsa.xml"),
                      DESIGN_FROM_ARGUMENT: None}.get(self.design, self.design)
            raise DesignError(f"{source}: {e}" if source else str(e)) from None

    def make_plant(self) -> Plant:
        """The seeded MuJoCo plant of ``params`` (the simulation, whatever ``--rig`` says)."""
        from dsa_mj.sim.plant import Plant

        return Plant(self.params, seed=self.seed)

    def make_rig(self):
        """The rig this run drives: the seeded MuJoCo plant, or with ``--rig HOST:PORT`` the lab
        rig over UDP behind the safety supervisor (it moves only with ``--arm``)."""
        if not self.options.rig:
            return self.make_plant()
        from hw.driver import UdpRig
        from hw.safety import SupervisedRig

        try:
            host, port = parse_rig_address(self.options.rig)
        except ValueError as e:
            raise SystemExit(f"--rig: {e}") from None
        return SupervisedRig(UdpRig(host, port, params=self.params, allow_arm=self.options.arm,
                                    timeout_s=self.options.rig_timeout_s))

    def simulate(self, controller_cls: Callable[[Design], Any], trajectory: Trajectory, duration_s: float,
                 recorder: RunRecorder | None = None, run: str | None = None) -> LoopResult:
        """One closed-loop run from rest at the trajectory's start: ``controller_cls(design)`` on a
        fresh rig (:meth:`make_rig`), the design from :meth:`make_design`; the rig is closed after.

        run: its name in result.json's ``runs`` (default: the recorder's run prefix, else the
        experiment's name). After SIGINT / SIGTERM no run starts (Interrupted), and a run the
        interrupt stopped raises Interrupted once its rig is closed: the experiment ends there
        (its recording keeps every tick up to the interrupt; result.json marks it)."""
        from dsa_mj.loop import LoopLimits, StopReason, run_loop

        name = run or (getattr(recorder, "prefix", "") or "").strip("/") or self.name
        check_interrupt()  # no further run starts after an interrupt
        design = self.make_design()
        rig = self.make_rig()
        try:
            self.run_status[name] = "running"
            with self.progress_bar(duration_s) as bar:
                res = run_loop(rig, controller_cls(design), trajectory, duration_s,
                               LoopLimits.from_rig(self.params), recorder=recorder, progress=bar,
                               arm=self.options.arm)
        except KeyboardInterrupt:
            self.run_status[name] = INTERRUPTED
            raise
        finally:
            if self.run_status.get(name) == "running":  # an error: the run did not end by itself
                self.run_status[name] = "failed"
            rig.close()
        self.run_status[name] = INTERRUPTED if res.reason is StopReason.INTERRUPTED else res.reason.value
        if res.reason is StopReason.INTERRUPTED or interrupt_requested():
            raise Interrupted(requested_signal() or signal.SIGINT)  # the experiment ends here
        return res

    def progress(self, message: str) -> None:
        """One line of progress on stderr, "[NAME] message" (long runs must show they are alive);
        above the bar of a loop that is running (:meth:`progress_bar`). Also where a run that no
        signal reaches (a worker's, dsa_mj.runtime.interrupts.request_stop) stops: Interrupted."""
        check_interrupt()
        if self.bar is not None:
            self.bar.line(message)
        elif not self.options.quiet:
            print(f"[{self.name}] {message}", file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def progress_bar(self, total: float, unit: str = "s", **how: Any) -> Iterator[Progress]:
        """The progress of ``total`` ``unit`` (default: simulated seconds) on stderr: a bar with ETA
        on a terminal, the lines "[NAME] t = 0.50 / 2.50 s" on a pipe; :meth:`progress` lines go
        above the bar meanwhile. ``how``: :class:`dsa_mj.runtime.progress.Progress`'s label, decimals,
        plain_counts (e.g. generations of a search: ``label="generation", decimals=0``)."""
        from dsa_mj.runtime.progress import Progress

        with Progress(total, unit, name=self.name, quiet=self.options.quiet, **how) as bar:
            self.bar = bar
            try:
                yield bar
            finally:
                self.bar = None


@dataclass
class Check:
    """One line of the paper-vs-simulation comparison.

    row: the id of the report row it feeds (one of its experiment's declared ``rows``), or None
    for a check that is in result.json only. passed: None for a check not evaluated (on a lab rig,
    one that needs the simulation's ground truth; ``note`` says why). kind: how the values are shown
    to people (a :data:`dsa_mj.units.KINDS` name, e.g. "percent" for a ratio; default: from the unit,
    :func:`dsa_mj.units.reading`). The other fields are what result.json holds.
    """

    row: str | None
    name: str
    paper: Any
    sim: Any
    unit: str
    tolerance: str
    passed: bool | None
    note: str = ""
    kind: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The check as result.json writes it (with its row id: what a sweep's claims select)."""
        d = {
            "row": self.row,
            "name": self.name,
            "paper": self.paper,
            "sim": self.sim,
            "unit": self.unit,
            "tolerance": self.tolerance,
            "pass": None if self.passed is None else bool(self.passed),
        }
        if self.note:
            d["note"] = self.note
        if self.kind:
            d["kind"] = self.kind
        return d


@dataclass
class Result:
    """What ``run`` returns: the figures in SI units (keys end in their unit) and the checks."""

    sim: dict[str, Any]
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ExperimentRun:
    """One finished run: ``result`` is what result.json holds; ``rows`` the report row id of each
    of its checks, in the order of ``result["checks"]``."""

    result: dict[str, Any]
    rows: tuple[str | None, ...]


def within_rel(sim: float, paper: float, rel: float) -> bool:
    """|sim - paper| <= rel |paper|, and sim is finite."""
    return math.isfinite(sim) and abs(sim - paper) <= rel * abs(paper)


class RunInterrupted(Interrupted):
    """SIGINT / SIGTERM ended an experiment; its result (marked "interrupted") is written.

    run: the :class:`ExperimentRun` (result.json's content); folder: where the unfinished run
    was kept (``OUT/NAME.interrupted``; ``OUT/NAME`` still holds the previous complete run)."""

    def __init__(self, signum: int, run: ExperimentRun, folder: Path):
        super().__init__(signum)
        self.run = run
        self.folder = folder


#: result.json's ``status``, and each check's
COMPLETE, INTERRUPTED = "complete", "interrupted"
PASS, FAIL, NOT_EVALUATED = "pass", "fail", "not evaluated"
#: the name an unfinished, interrupted run is kept under: OUT/NAME.interrupted
INTERRUPTED_SUFFIX = "interrupted"


def unevaluated_checks(experiment: Experiment, note: str = "") -> list[dict[str, Any]]:
    """One check per declared report row, not evaluated (``pass`` null): the checks of a run that
    an interrupt ended before the experiment could evaluate its own."""
    return [{"name": row.quantity, "paper": row.paper, "sim": None, "unit": "", "tolerance": "", "pass": None,
             "status": NOT_EVALUATED, **({"note": note} if note else {})} for row in experiment.rows]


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
                   design_params: RigParams | None = None) -> dict[str, Any]:
    """Run one experiment and write ``OUT/NAME/result.json``; return the result dict.

    params: the rig's parameters (default: ``options.config`` over models/dsa.xml).
    design_params: what the controllers are designed from (default: ``options.design_config``
    if given, else ``params`` itself).
    With ``options.rerun == "web"`` (and no viewer given in ``options.web_url``) the run streams to
    a web viewer served here while it goes on (:func:`live_viewer`).
    """
    with live_viewer(options, Path(options.out) / name) as options:
        return execute_experiment(name, options, params, design_params).result


@contextlib.contextmanager
def live_viewer(options: RunOptions, saved: Path) -> Iterator[RunOptions]:
    """``--rerun web``: serve a web viewer for the run(s) within (URL printed on stderr), and yield the
    options naming it (``web_url``); stopped after them, or kept up until Ctrl-C with
    ``keep_serving``. saved: where the recordings go (named in the last line). Other modes, or a
    viewer already named: the options as they are."""
    if options.rerun != "web" or options.web_url:
        yield options
        return
    from dsa_mj.record import LiveViewer

    with LiveViewer(port=options.web_port, host=options.web_host, keep_serving=options.keep_serving,
                    saved=saved) as live:
        yield replace(options, web_url=live.grpc_url)


def execute_experiment(name: str, options: RunOptions, params: RigParams | None = None,
                       design_params: RigParams | None = None) -> ExperimentRun:
    """:func:`run_experiment`, returning the report row of each check too.

    The run writes into a staging folder beside ``OUT/NAME`` (dsa_mj/runtime/runfolder.py: locked, so a
    second run into the same folder is refused in one line) and replaces ``OUT/NAME`` only when
    it is complete: result.json written atomically after the recording is closed. A run that
    fails leaves the previous complete run in place. SIGINT / SIGTERM: the run in progress stops,
    no further run starts, result.json says which runs were interrupted and marks every check
    "not evaluated"; the unfinished run is kept as ``OUT/NAME.interrupted`` (``OUT/NAME`` keeps
    the previous complete run) and :class:`RunInterrupted` is raised.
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
    if options.trajectory is not None and experiment.trajectory_run is None:
        takers = ", ".join(e.name for e in SUITE if e.trajectory_run is not None)
        raise SystemExit(f"{name} takes no move file (--trajectory); these do: {takers}")
    module = importlib.import_module(experiment.module)
    check_interrupt()  # nothing starts after an interrupt (reproduce's next job)
    with RunFolder(options.out, name) as folder:
        figures = folder.path / "figures"
        if options.figures:
            figures.mkdir()
        ctx = RunContext(experiment=experiment, options=options, params=rig.params,
                         design_params=design_rig.params, folder=folder.path, figures=figures, design=design,
                         provenance=provenance)
        t0 = time.perf_counter()
        result: Result | None = None
        signum: int | None = None
        try:
            result = module.run(ctx)
        except BaseException as e:  # SIGINT / SIGTERM (dsa_mj/runtime/interrupts.py), or a bare Ctrl-C
            cause = None if isinstance(e, SystemExit) else interrupt_behind(e)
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
            if signum is None:
                folder.commit()
            else:
                note = (f"interrupted by {signal_name(signum)}: this run never replaced {folder.target}, "
                        "which holds the previous complete run")
                kept = folder.set_aside(INTERRUPTED_SUFFIX, note)
    if signum is not None:
        if not options.quiet:
            during = ", ".join(r for r, st in out["runs"].items() if st == INTERRUPTED) or "the run"
            print(f"[{name}] interrupted by {signal_name(signum)} during {during}: the unfinished run is in "
                  f"{kept} (checks not evaluated); {folder.target} is unchanged", file=sys.stderr, flush=True)
        raise RunInterrupted(signum, run, kept)
    if not options.quiet:
        print(format_checks(name, out["checks"]))
        print(f"wrote {folder.target / 'result.json'} ({wall:.1f} s)")
    return run


def _result_json(ctx: RunContext, result: Result | None, signum: int | None, wall_s: float) -> dict[str, Any]:
    """result.json's content (DESIGN section 5): a complete run's checks pass or fail; an
    interrupted run's (its own if it got that far, else one per declared report row) are not
    evaluated (``pass`` null), and ``interrupted`` names the signal and the runs it stopped."""
    experiment = ctx.experiment
    runs = dict(ctx.run_status)
    if signum is not None:
        for r in ctx.runs:
            runs.setdefault(r, "not started")
        if not ctx.runs and not runs:
            runs[experiment.name] = INTERRUPTED
        for r, status in runs.items():
            if status == "running":
                runs[r] = INTERRUPTED
    checks = [c.to_dict() for c in result.checks] if result is not None else unevaluated_checks(experiment)
    for c in checks:
        if signum is None:  # pass None: not measurable here (e.g. ground truth on a lab rig)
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
        "status": COMPLETE if signum is None else INTERRUPTED,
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
    return to_jsonable(out)


def format_checks(name: str, checks: list[dict[str, Any]]) -> str:
    """A plain-text table of checks, values in the units people read (:func:`dsa_mj.units.reading`:
    "25.8 nm", "571 ms", "97.0 %"; result.json keeps SI)."""
    from dsa_mj.units import reading

    rows = [("check", "paper", "simulated", "tolerance", "pass")]
    for c in checks:
        kind = c.get("kind")
        verdict = "not evaluated" if c["pass"] is None else "PASS" if c["pass"] else "FAIL"
        rows.append((c["name"], reading(c["paper"], c["unit"], kind), reading(c["sim"], c["unit"], kind),
                     c["tolerance"], verdict))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"== {name} =="]
    for r in rows:
        lines.append("  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``dsa-mj run`` (and of ``python -m experiments.NAME``)."""
    p.add_argument("--seed", type=seed, default=0, help="seed of every random process (default 0)")
    p.add_argument("--smoke", action="store_true", help="short horizon, for tests")
    p.add_argument("--out", type=output_folder, default=Path("runs"), help="output folder (default runs/)")
    p.add_argument("--rerun", choices=("off", "save", "spawn", "web"), default="save",
                   help="rerun recording: save (default), spawn a live native viewer, web (serve a live "
                        "web viewer to a browser; the URL is printed), or off")
    add_web_arguments(p)
    p.add_argument("--config", type=config_file, default=None, help="TOML file overriding rig parameters")
    p.add_argument("--design-config", type=config_file, default=None, metavar="FILE",
                   help="design the controllers from this configuration instead of the rig's own "
                        "(model mismatch; read like --config)")
    p.add_argument("--rig", type=rig_address, default=None, metavar="HOST:PORT", help="run against a lab rig")
    p.add_argument("--arm", action="store_true", help="allow the lab rig to move (with --rig)")
    p.add_argument("--rig-timeout", type=positive_seconds, default=0.05, metavar="S",
                   help="link-loss timeout with --rig, s (default 0.05; more for a lock-step emulator)")
    p.add_argument("--quiet", action="store_true", help="no progress or table output")
    p.add_argument("--trajectory", type=Path, default=None, metavar="FILE",
                   help="also run this move file, e.g. fastest_move's best_move.toml (fast_positioning)")


def options_from_args(a: argparse.Namespace) -> RunOptions:
    port, host, keep = web_settings(a)
    return RunOptions(seed=a.seed, smoke=a.smoke, out=a.out, rerun=a.rerun, config=a.config,
                      rig=a.rig, arm=a.arm, rig_timeout_s=a.rig_timeout, quiet=a.quiet,
                      design_config=a.design_config, web_port=port, web_host=host,
                      keep_serving=keep, trajectory=a.trajectory)


def main_for(name: str, argv: list[str] | None = None) -> None:
    """Entry point of ``python -m experiments.NAME``: runs it and exits with the command's code, as
    ``dsa-mj run NAME`` does (dsa_mj/cli/entry.py: 2 for a user error, in one line; 130 / 143 after
    SIGINT / SIGTERM; 0 quietly when the output pipe is closed)."""
    from dsa_mj.cli.entry import run_as_command

    prog = f"python -m experiments.{name}"

    def command() -> int:
        p = OneLineParser(prog=prog)
        add_run_arguments(p)
        run_experiment(name, options_from_args(p.parse_args(argv)))
        return 0

    sys.exit(run_as_command(prog, command))
