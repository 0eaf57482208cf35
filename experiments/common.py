"""The run layer and the result-file contract shared by every experiment (DESIGN section 5).

An experiment module ``experiments/<name>.py`` declares itself once, at its top, with
``SUITE.add(Experiment(...))`` (experiments/registry.py: name, paper figure, runs, report rows, ...),
defines

    def run(ctx: RunContext) -> Result   # the work; figures go to ctx.figures

and ends with ``if __name__ == "__main__": main_for("<name>")``. ``run_experiment`` makes the
run folder ``OUT/NAME/``, calls ``run``, writes ``result.json`` and prints the checks.

The run context builds what an experiment needs: the plant from ``ctx.params`` (the rig), the
controllers' design from ``ctx.design_params`` (the rig's own parameters unless
``--design-config`` says otherwise: model mismatch), the closed loop (``ctx.simulate``) and the
recording (``ctx.recorder``, with the experiment's runs and the rig's sampling rate).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dsa_mj.argtypes import OneLineParser, config_file, output_folder, positive_seconds, rig_address, seed
from dsa_mj.params import RigParams
from dsa_mj.provenance import to_jsonable, versions
from experiments.registry import SUITE, Experiment

if TYPE_CHECKING:
    from collections.abc import Callable

    from dsa_mj.design import Design
    from dsa_mj.loop import LoopResult
    from dsa_mj.plant import Plant
    from dsa_mj.record import Recorder, RunRecorder
    from dsa_mj.trajectory import Trajectory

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
    rerun: str = "save"  # off | save | spawn
    config: Path | None = None
    rig: str | None = None  # HOST:PORT of a lab rig (hardware mode) or None for the simulation
    arm: bool = False
    rig_timeout_s: float = 0.05  # link-loss timeout of the lab-rig driver; a lock-step emulator needs more
    quiet: bool = False
    design_config: Path | None = None  # design the controllers from this rig file instead of the rig's own


@dataclass
class RunContext:
    """What an experiment's ``run`` gets: its declaration, the options, the rig's parameters and
    those its controllers are designed from, its folders, and the builders of plant, design, loop
    and recording.

    params: the rig's parameters (models/dsa.xml, ``--config``): the plant is built from them.
    design_params: what the controllers are designed from (``--design-config``; by default the
        very same ``params``). design: where they came from, as result.json records it ("rig",
        the design config's path, or "custom").
    """

    experiment: Experiment
    options: RunOptions
    params: RigParams
    design_params: RigParams
    folder: Path
    figures: Path
    design: str = DESIGN_FROM_RIG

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
    def seed(self) -> int:
        return self.options.seed

    @property
    def smoke(self) -> bool:
        return self.options.smoke

    def recorder(self, **metadata: Any) -> Recorder:
        """The run's rerun recording (``--rerun off|save|spawn``) as a context manager:
        ``with ctx.recorder() as rec: ...`` leaves FOLDER/recording.rrd even if the run fails.

        It holds the experiment's declared runs (``rec.run(name)``), ticks at the rig's sampling
        rate, and logs the rig's parameters, where the design came from and ``metadata``. Its
        layout is the one the declaration names (``experiment.blueprint``).
        """
        from dsa_mj.record import Recorder

        info: dict[str, Any] = {"rig": self.params.to_dict(), "design": self.design}
        if self.design_params != self.params:
            info["design_rig"] = self.design_params.to_dict()
        return Recorder(self.folder, self.options.rerun, experiment=self.name, paper_figure=self.paper,
                        description=self.description, metadata={**info, **metadata}, seed=self.seed,
                        runs=self.experiment.runs, blueprint=self.experiment.blueprint, fs=self.params.fs_hz,
                        versions=versions())

    def make_design(self) -> Design:
        """The controllers' design (Sec. 4), from ``design_params``."""
        from dsa_mj.design import make_design

        return make_design(params=self.design_params)

    def make_plant(self) -> Plant:
        """The seeded MuJoCo plant of ``params`` (the simulation, whatever ``--rig`` says)."""
        from dsa_mj.plant import Plant

        return Plant(self.params, seed=self.seed)

    def make_rig(self):
        """The rig this run drives: the seeded MuJoCo plant, or with ``--rig HOST:PORT`` the lab
        rig over UDP behind the safety supervisor (it moves only with ``--arm``)."""
        if not self.options.rig:
            return self.make_plant()
        from hw.driver import UdpRig
        from hw.safety import SupervisedRig

        host, sep, port = self.options.rig.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise SystemExit(f"--rig must be HOST:PORT, got {self.options.rig!r}")
        return SupervisedRig(UdpRig(host.strip("[]"), int(port), params=self.params,
                                    allow_arm=self.options.arm, timeout_s=self.options.rig_timeout_s))

    def simulate(self, controller_cls: Callable[[Design], Any], trajectory: Trajectory, duration_s: float,
                 recorder: RunRecorder | None = None) -> LoopResult:
        """One closed-loop run from rest at the trajectory's start: ``controller_cls(design)`` on a
        fresh rig (:meth:`make_rig`), the design from :meth:`make_design`; the rig is closed after."""
        from dsa_mj.loop import LoopLimits, run_loop

        rig = self.make_rig()
        design = self.make_design()
        try:
            return run_loop(rig, controller_cls(design), trajectory, duration_s,
                            LoopLimits.from_rig(self.params), recorder=recorder, progress=self.progress,
                            arm=self.options.arm)
        finally:
            rig.close()

    def require_simulation(self) -> None:
        """Refuse ``--rig`` for an experiment that needs the simulation's internals (ground truth,
        the push test, a free carriage), rather than ignore it."""
        if self.options.rig:
            raise SystemExit(f"{self.name}: identifies the simulated rig and has no hardware mode; "
                             "run control_comparison or fast_positioning against a lab rig")

    def progress(self, message: str) -> None:
        """One line of progress on stderr (long runs must show they are alive)."""
        if not self.options.quiet:
            print(f"[{self.name}] {message}", file=sys.stderr, flush=True)


@dataclass
class Check:
    """One line of the paper-vs-simulation comparison.

    row: the id of the report row it feeds (one of its experiment's declared ``rows``), or None
    for a check that is in result.json only. The other fields are what result.json holds.
    """

    row: str | None
    name: str
    paper: Any
    sim: Any
    unit: str
    tolerance: str
    passed: bool
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The check as result.json writes it (the row id is not written: reproduce gets it from
        :class:`ExperimentRun`)."""
        d = {
            "name": self.name,
            "paper": self.paper,
            "sim": self.sim,
            "unit": self.unit,
            "tolerance": self.tolerance,
            "pass": bool(self.passed),
        }
        if self.note:
            d["note"] = self.note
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


def run_experiment(name: str, options: RunOptions, params: RigParams | None = None,
                   design_params: RigParams | None = None) -> dict[str, Any]:
    """Run one experiment and write ``OUT/NAME/result.json``; return the result dict.

    params: the rig's parameters (default: ``options.config`` over models/dsa.xml).
    design_params: what the controllers are designed from (default: ``options.design_config``
    if given, else ``params`` itself).
    """
    return execute_experiment(name, options, params, design_params).result


def execute_experiment(name: str, options: RunOptions, params: RigParams | None = None,
                       design_params: RigParams | None = None) -> ExperimentRun:
    """:func:`run_experiment`, returning the report row of each check too."""
    if name not in SUITE:
        raise SystemExit(f"unknown experiment '{name}'; choose one of: {', '.join(SUITE.names())}")
    experiment = SUITE[name]
    module = importlib.import_module(experiment.module)
    if params is None:
        params = RigParams.from_toml(options.config) if options.config else RigParams.default()
    if design_params is not None:
        design = DESIGN_FROM_ARGUMENT
    elif options.design_config is not None:
        design_params, design = RigParams.from_toml(options.design_config), str(options.design_config)
    else:
        design_params, design = params, DESIGN_FROM_RIG
    folder = Path(options.out) / name
    figures = folder / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    ctx = RunContext(experiment=experiment, options=options, params=params, design_params=design_params,
                     folder=folder, figures=figures, design=design)
    t0 = time.perf_counter()
    result: Result = module.run(ctx)
    wall = time.perf_counter() - t0
    out = {
        "experiment": name,
        "paper": experiment.paper,
        "description": experiment.description,
        "seed": options.seed,
        "smoke": options.smoke,
        "design": design,
        "versions": versions(),
        "wall_time_s": wall,
        "sim": result.sim,
        "checks": [c.to_dict() for c in result.checks],
        "notes": result.notes,
    }
    out = to_jsonable(out)
    (folder / "result.json").write_text(json.dumps(out, indent=2) + "\n")
    if not options.quiet:
        print(format_checks(name, out["checks"]))
        print(f"wrote {folder / 'result.json'} ({wall:.1f} s)")
    return ExperimentRun(result=out, rows=tuple(c.row for c in result.checks))


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def format_checks(name: str, checks: list[dict[str, Any]]) -> str:
    """A plain-text table of checks."""
    rows = [("check", "paper", "sim", "unit", "tolerance", "pass")]
    for c in checks:
        rows.append((c["name"], _fmt(c["paper"]), _fmt(c["sim"]), c["unit"], c["tolerance"],
                     "PASS" if c["pass"] else "FAIL"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"== {name} =="]
    for r in rows:
        lines.append("  ".join(s.ljust(w) for s, w in zip(r, widths, strict=True)))
    return "\n".join(lines)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``dsa-mj run`` (and of ``python -m experiments.NAME``)."""
    p.add_argument("--seed", type=seed, default=0, help="seed of every random process (default 0)")
    p.add_argument("--smoke", action="store_true", help="short horizon, for tests")
    p.add_argument("--out", type=output_folder, default=Path("runs"), help="output folder (default runs/)")
    p.add_argument("--rerun", choices=("off", "save", "spawn"), default="save",
                   help="rerun recording: save (default), spawn a live viewer, or off")
    p.add_argument("--config", type=config_file, default=None, help="TOML file overriding rig parameters")
    p.add_argument("--design-config", type=config_file, default=None, metavar="FILE",
                   help="design the controllers from this configuration instead of the rig's own "
                        "(model mismatch; read like --config)")
    p.add_argument("--rig", type=rig_address, default=None, metavar="HOST:PORT", help="run against a lab rig")
    p.add_argument("--arm", action="store_true", help="allow the lab rig to move (with --rig)")
    p.add_argument("--rig-timeout", type=positive_seconds, default=0.05, metavar="S",
                   help="link-loss timeout with --rig, s (default 0.05; more for a lock-step emulator)")
    p.add_argument("--quiet", action="store_true", help="no progress or table output")


def options_from_args(a: argparse.Namespace) -> RunOptions:
    return RunOptions(seed=a.seed, smoke=a.smoke, out=a.out, rerun=a.rerun, config=a.config,
                      rig=a.rig, arm=a.arm, rig_timeout_s=a.rig_timeout, quiet=a.quiet,
                      design_config=a.design_config)


def main_for(name: str, argv: list[str] | None = None) -> None:
    """Entry point of ``python -m experiments.NAME``: runs it and exits with the command's code
    (2 for a user error, in one line; 130 / 143 after SIGINT / SIGTERM)."""
    from dsa_mj.interrupts import run_command
    from dsa_mj.usererrors import guarded

    prog = f"python -m experiments.{name}"

    def command() -> int:
        p = OneLineParser(prog=prog)
        add_run_arguments(p)
        run_experiment(name, options_from_args(p.parse_args(argv)))
        return 0

    sys.exit(run_command(guarded, prog, command, prog=prog))
