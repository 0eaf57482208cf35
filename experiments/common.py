"""What an experiment works with (docs/design.md §5): its options, its run context, its checks and
its result.

An experiment module ``experiments/<name>.py`` declares itself once, at its top, with
``SUITE.add(Experiment(...))`` (experiments/registry.py: name, paper figure, runs, report rows, ...),
and defines

    def run(ctx: RunContext) -> Result   # the work; figures go to ctx.figures if ctx.draws_figures

and, if it has more to say at the end than its checks, ``terminal_summary(result, folder) -> list[str]``
(result: result.json's content; folder: the run folder): lines ``dsa-mj run`` prints after the checks.

``experiments.run.run_experiment`` makes the run folder ``OUT/NAME/``, calls ``run``, writes
``result.json`` and prints the checks (``dsa-mj run NAME``, dsa_mj/cli/main.py).

The run context builds what an experiment needs: the plant from ``ctx.params`` (the rig), the
controllers' design from ``ctx.design_params`` (the rig's own parameters unless
``--design-config`` says otherwise: model mismatch), the closed loop (``ctx.simulate``) and the
recording (``ctx.recorder``, with the experiment's runs and the rig's sampling rate).
"""

from __future__ import annotations

import contextlib
import math
import re
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dsa_mj.params import RigParams
from dsa_mj.rig import CompiledLoopRig
from dsa_mj.runtime.interrupts import Interrupted, check_interrupt, interrupt_requested, requested_signal
from dsa_mj.runtime.provenance import versions
from dsa_mj.units import factor
from experiments.registry import Experiment
from experiments.rigs import RigOptions

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from dsa_mj.design import Design
    from dsa_mj.loop import LoopResult
    from dsa_mj.loop.feedforward import Feedforward
    from dsa_mj.record import Recorder, RunRecorder
    from dsa_mj.rig import Rig
    from dsa_mj.runtime.progress import Progress
    from dsa_mj.sim.plant import Plant
    from dsa_mj.trajectory.moves import Trajectory
    from experiments.user_controller import UserController

#: carriage position for the measurements at rest, m: the middle of the paper's 100 mm travel
MID_TRAVEL_M = 0.05

#: result.json's ``design`` entry when the controllers are designed from the rig's own parameters
DESIGN_FROM_RIG = "rig"
#: ... and when ``run_experiment`` was given ``design_params`` in memory
DESIGN_FROM_ARGUMENT = "custom"

#: result.json's ``status``, and each check's
COMPLETE, INTERRUPTED, STOPPED = "complete", "interrupted", "stopped"
PASS, FAIL, NOT_EVALUATED = "pass", "fail", "not evaluated"
#: result.json's ``runs`` entry of a run that a rig fault ended before or between its ticks
RIG_FAULT = "rig fault"


class RunStopped(Exception):
    """A loop run of the experiment ended before its end (any stop reason but completion: an end
    stop, a lost lock, a saturated force, a supervisor trip, a rig fault): the experiment ends
    there, no further run starts, and its result is "stopped" (experiments/run.py).

    run: the run's name (result.json's ``runs``); message: why it stopped, as the loop words it
    (:func:`dsa_mj.loop.signals.stop_message`)."""

    def __init__(self, run: str, message: str):
        super().__init__(f"{run} stopped: {message}")
        self.run = run
        self.message = message


def is_rig_fault(error: BaseException) -> bool:
    """Is ``error`` a :class:`hw.safety.RigFault` (looked up only if hw.safety is loaded: a rig fault
    cannot have been raised otherwise)?"""
    cls = getattr(sys.modules.get("hw.safety"), "RigFault", None)
    return isinstance(cls, type) and isinstance(error, cls)


@dataclass
class CommandOptions(RigOptions):
    """What every command that drives a rig takes (``run``, ``reproduce``, ``calibrate``): the rig
    (:class:`experiments.rigs.RigOptions`), the seed, the output folder, the recording and its live
    viewer, and whether to print progress. Their command-line options: dsa_mj/cli/options.py."""

    seed: int = 0
    out: Path = Path("runs")
    rerun: str = "save"  # off | save | spawn | web (calibrate: no spawn)
    web_port: int | None = None  # --rerun web: the viewer page's port (its data on P + 1); None: the viewer's
    web_host: str | None = None  # --rerun web: bind address (0.0.0.0: every interface); None: the viewer's
    keep_serving: bool = False  # --rerun web: keep the viewer up after the run until Ctrl-C
    web_url: str | None = None  # --rerun web: the running viewer's gRPC proxy (experiments.run.live_viewer)
    quiet: bool = False


@dataclass
class RunOptions(CommandOptions):
    """The options of one experiment's run (``dsa-mj run``, ``reproduce``, a sweep's tasks)."""

    smoke: bool = False
    config: Path | None = None
    design_config: Path | None = None  # design the controllers from this rig file instead of the rig's own
    trajectory: Path | None = None  # a move file (dsa_mj.trajectory.optimal): adds the trajectory_run
    #: your controller, MODULE:NAME or FILE.py:NAME (experiments/user_controller.py), in place of the
    #: paper's in the experiments that take one (``Experiment.takes_controller``); None: the paper's
    controller: str | None = None
    #: a learned feedforward (``dsa-mj learn``'s feedforward.npz) applied to the run it was learned for
    #: (dsa_mj/loop/feedforward.py); None: none
    feedforward: Path | None = None
    #: learn a feedforward for the experiment's moves by iterative learning control before judging them
    #: (``Experiment.takes_learn``: fastest_move); False: no learning
    learn: bool = False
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
        "interrupted" | "rig fault"} (:meth:`simulate` fills it; result.json's ``runs``).
    stop_messages: why each run that stopped early stopped, {run: the loop's message}
        (result.json's ``stopped``).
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
    stop_messages: dict[str, str] = field(default_factory=dict)
    user_controller: UserController | None = None  #: ``--controller``, loaded and probed
    feedforward: Feedforward | None = None  #: ``--feedforward``, loaded and checked against the runs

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

    def controller(self, paper: Callable[[Design], Any]) -> Callable[[Design], Any]:
        """What builds a run's controller from the design: ``paper`` (the paper's controller class,
        e.g. DSAController), or with ``--controller`` yours (``NAME(design, **params)``,
        experiments/user_controller.py) in an experiment that takes one."""
        return self.user_controller.build if self.user_controller is not None else paper

    def make_plant(self) -> Plant:
        """The seeded MuJoCo plant of ``params`` (the simulation, whatever ``--rig`` says)."""
        from dsa_mj.sim.plant import Plant

        return Plant(self.params, seed=self.seed)

    def make_rig(self, trial: int = 0) -> Rig:
        """The rig this run drives: the seeded MuJoCo plant of ``params``, or with ``--rig HOST:PORT``
        the lab rig over UDP behind the safety supervisor (refused without ``--arm``:
        :meth:`experiments.rigs.RigOptions.require_arm`; :meth:`experiments.rigs.RigOptions.make_rig`)."""
        self.options.require_arm(self.name)
        return self.options.make_rig(self.params, self.seed, trial)

    def simulate(self, controller_cls: Callable[[Design], Any], trajectory: Trajectory, duration_s: float,
                 recorder: RunRecorder | None = None, run: str | None = None, trial: int = 0,
                 feedforward: Feedforward | None = None) -> LoopResult:
        """One closed-loop run from rest at the trajectory's start: ``controller_cls(design)`` on a
        fresh rig (:meth:`make_rig`), the design from :meth:`make_design`; the rig is closed after.

        run: its name in result.json's ``runs`` (default: the recorder's run prefix, else the
        experiment's name). trial: the simulated rig's trial (:meth:`make_rig`). feedforward: a
        learned table added to the controller's commands (dsa_mj/loop/feedforward.py); None: the one
        ``--feedforward`` gives this run (:meth:`feedforward_for`), if any.
        After SIGINT / SIGTERM no run starts (Interrupted), and a run the
        interrupt stopped raises Interrupted once its rig is closed: the experiment ends there
        (its recording keeps every tick up to the interrupt; result.json marks it). A run that
        stopped early for any other reason raises :class:`RunStopped` the same way, and so does a
        rig fault (:class:`hw.safety.RigFault`) once a run of the experiment has started (before
        that it is a rig nobody serves: the user's to fix)."""
        from dsa_mj.loop import LoopLimits, StopReason, run_loop

        name = run or (getattr(recorder, "prefix", "") or "").strip("/") or self.name
        check_interrupt()  # no further run starts after an interrupt
        design = self.make_design()
        earlier = bool(self.run_status)  # a run of this experiment has already driven the rig
        rig = None
        try:
            self.run_status[name] = "running"
            if feedforward is None:
                feedforward = self.feedforward_for(name, trajectory)
            rig = self.make_rig(trial)
            with self.progress_bar(duration_s) as bar:
                res = run_loop(rig, controller_cls(design), trajectory, duration_s,
                               LoopLimits.from_rig(self.params), recorder=recorder, progress=bar,
                               arm=self.options.arm, feedforward=feedforward)
        except KeyboardInterrupt:
            self.run_status[name] = INTERRUPTED
            raise
        except Exception as e:
            if not (is_rig_fault(e) and (earlier or getattr(e, "tick", 0) > 0)):
                raise
            self.run_status[name] = RIG_FAULT  # the rig failed during the experiment: not the user's
            self.stop_messages[name] = f"rig fault: {e.reason.value} at tick {e.tick}: {e}"
            raise RunStopped(name, self.stop_messages[name]) from None
        finally:
            if self.run_status.get(name) == "running":  # an error: the run did not end by itself
                self.run_status[name] = "failed"
            if rig is not None:
                if isinstance(rig, CompiledLoopRig) and rig.scheduling is not None:  # the compiled rig loop's
                    hardware = self.provenance.setdefault("hardware", {})
                    hardware["scheduling"] = rig.scheduling.as_dict()
                    hardware.setdefault("timing", {})[name] = rig.timing  # each run's: misses, catch-ups
                rig.close()
        if recorder is not None and res.controller_signals:  # the controller's own, once the run ended
            recorder.log_controller_signals(0, res.controller_signals, res.controller_units)
        self.run_status[name] = INTERRUPTED if res.reason is StopReason.INTERRUPTED else res.reason.value
        if res.reason is StopReason.INTERRUPTED or interrupt_requested():
            raise Interrupted(requested_signal() or signal.SIGINT)  # the experiment ends here
        if not res.completed:  # the experiment ends here too: its checks cannot be evaluated
            self.stop_messages[name] = res.message or res.reason.value
            raise RunStopped(name, self.stop_messages[name])
        return res

    def feedforward_for(self, run: str, trajectory: Trajectory) -> Feedforward | None:
        """The ``--feedforward`` table if it was learned for ``run`` with this record's timing (its
        move starting at the trajectory's t0), else None. A table of the run learned with another
        start is refused (ConfigError, one line): its ticks would fall at the wrong places."""
        ff = self.feedforward
        if ff is None or ff.about.get("run") != run:
            return None
        t0 = ff.about.get("t0_s")
        if t0 is None or not math.isclose(float(t0), trajectory.t0_s, abs_tol=1e-12):
            from dsa_mj.params import ConfigError

            raise ConfigError(f"--feedforward: {self.options.feedforward}: learned with the move starting at "
                              f"{t0} s, this run's starts at {trajectory.t0_s:g} s (learn and run both with "
                              "--smoke, or both without)")
        return ff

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


def within_rel(sim: float, paper: float, rel: float) -> bool:
    """|sim - paper| <= rel |paper|, and sim is finite."""
    return math.isfinite(sim) and abs(sim - paper) <= rel * abs(paper)


#: a check's tolerance "within a factor f of the paper's value, either way" (:func:`factor_tolerance`)
FACTOR_TOLERANCE = re.compile(r"^within (\d+(?:\.\d+)?)x either way$")


def factor_tolerance(f: float) -> str:
    """The tolerance text of a check held within a factor ``f`` of the paper's value either way
    ("within 3.16x either way"); reports read ``f`` back with :func:`tolerance_factor` and print
    the ratio beside it."""
    return f"within {factor(f)} either way"


def tolerance_factor(tolerance: str) -> float | None:
    """``f`` of a :func:`factor_tolerance` text, None for any other tolerance."""
    m = FACTOR_TOLERANCE.match(str(tolerance))
    return float(m.group(1)) if m else None


def within_factor(sim: float, paper: float, f: float) -> bool:
    """paper / f <= sim <= paper f (paper > 0), and sim is finite."""
    return math.isfinite(sim) and paper / f <= sim <= paper * f


def off_by(sim: float, paper: float) -> float:
    """How far apart two positive values are as a factor >= 1: max(sim / paper, paper / sim); nan
    unless both are finite and > 0."""
    if not (math.isfinite(sim) and math.isfinite(paper) and sim > 0 and paper > 0):
        return math.nan
    return max(sim / paper, paper / sim)

