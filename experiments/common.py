"""The result-file contract shared by every experiment (DESIGN section 5).

An experiment module ``experiments/<name>.py`` defines

    PAPER = "Fig. 4, Table 1"            # what it reproduces
    DESCRIPTION = "one line"
    def run(ctx: RunContext) -> Result   # the work; figures go to ctx.figures

and ends with ``if __name__ == "__main__": main_for("<name>")``. ``run_experiment`` makes the
run folder ``OUT/NAME/``, calls ``run``, writes ``result.json`` and prints the checks.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dsa_mj.argtypes import OneLineParser, config_file, output_folder, positive_seconds, rig_address, seed
from dsa_mj.params import RigParams

#: carriage position for the measurements at rest, m: the middle of the paper's 100 mm travel
MID_TRAVEL_M = 0.05

EXPERIMENTS = (
    "frequency_response",
    "floor_disturbance",
    "friction",
    "fine_loop",
    "sliding_mode",
    "control_comparison",
    "fast_positioning",
)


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


@dataclass
class RunContext:
    """What an experiment's ``run`` gets: options, rig parameters, its folders, a progress hook."""

    name: str
    options: RunOptions
    rig: RigParams
    folder: Path
    figures: Path
    paper: str = ""
    description: str = ""

    @property
    def seed(self) -> int:
        return self.options.seed

    @property
    def smoke(self) -> bool:
        return self.options.smoke

    def recorder(self, runs: tuple[str, ...] | None = None):
        """The run's rerun recording (``--rerun off|save|spawn``) as a context manager:
        ``with ctx.recorder() as rec: ...`` leaves FOLDER/recording.rrd even if the run fails."""
        from dsa_mj.record import Recorder

        return Recorder(self.folder, self.options.rerun, experiment=self.name, paper_figure=self.paper,
                        description=self.description, metadata={"rig": self.rig.to_dict()},
                        seed=self.seed, runs=runs, fs=self.rig.fs_hz, versions=versions())

    def make_rig(self):
        """The rig this run drives: the seeded MuJoCo plant, or with ``--rig HOST:PORT`` the lab
        rig over UDP behind the safety supervisor (it moves only with ``--arm``)."""
        if not self.options.rig:
            from dsa_mj.plant import Plant

            return Plant(self.rig, seed=self.seed)
        from hw.driver import UdpRig
        from hw.safety import SupervisedRig

        host, sep, port = self.options.rig.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise SystemExit(f"--rig must be HOST:PORT, got {self.options.rig!r}")
        return SupervisedRig(UdpRig(host.strip("[]"), int(port), rig=self.rig, allow_arm=self.options.arm,
                                    timeout_s=self.options.rig_timeout_s))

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
    """One line of the paper-vs-simulation comparison."""

    name: str
    paper: Any
    sim: Any
    unit: str
    tolerance: str
    passed: bool
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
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


def within_rel(sim: float, paper: float, rel: float) -> bool:
    """|sim - paper| <= rel |paper|, and sim is finite."""
    return math.isfinite(sim) and abs(sim - paper) <= rel * abs(paper)


def versions() -> dict[str, str]:
    """Versions of the libraries a result depends on."""
    out = {"python": platform.python_version()}
    for mod in ("mujoco", "numpy", "scipy", "control", "filterpy", "rerun"):
        try:
            out[mod] = importlib.import_module(mod).__version__
        except Exception:  # a missing optional library is recorded, not fatal
            out[mod] = "missing"
    return out


def _jsonable(x: Any) -> Any:
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def run_experiment(name: str, options: RunOptions) -> dict[str, Any]:
    """Run one experiment and write ``OUT/NAME/result.json``; return the result dict."""
    if name not in EXPERIMENTS:
        raise SystemExit(f"unknown experiment '{name}'; choose one of: {', '.join(EXPERIMENTS)}")
    module = importlib.import_module(f"experiments.{name}")
    rig = RigParams.from_toml(options.config) if options.config else RigParams.default()
    folder = Path(options.out) / name
    figures = folder / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    ctx = RunContext(name=name, options=options, rig=rig, folder=folder, figures=figures,
                     paper=getattr(module, "PAPER", ""), description=getattr(module, "DESCRIPTION", ""))
    t0 = time.perf_counter()
    result: Result = module.run(ctx)
    wall = time.perf_counter() - t0
    out = {
        "experiment": name,
        "paper": getattr(module, "PAPER", ""),
        "description": getattr(module, "DESCRIPTION", ""),
        "seed": options.seed,
        "smoke": options.smoke,
        "versions": versions(),
        "wall_time_s": wall,
        "sim": result.sim,
        "checks": [c.to_dict() for c in result.checks],
        "notes": result.notes,
    }
    out = _jsonable(out)
    (folder / "result.json").write_text(json.dumps(out, indent=2) + "\n")
    if not options.quiet:
        print(format_checks(name, out["checks"]))
        print(f"wrote {folder / 'result.json'} ({wall:.1f} s)")
    return out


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
    p.add_argument("--rig", type=rig_address, default=None, metavar="HOST:PORT", help="run against a lab rig")
    p.add_argument("--arm", action="store_true", help="allow the lab rig to move (with --rig)")
    p.add_argument("--rig-timeout", type=positive_seconds, default=0.05, metavar="S",
                   help="link-loss timeout with --rig, s (default 0.05; more for a lock-step emulator)")
    p.add_argument("--quiet", action="store_true", help="no progress or table output")


def options_from_args(a: argparse.Namespace) -> RunOptions:
    return RunOptions(seed=a.seed, smoke=a.smoke, out=a.out, rerun=a.rerun, config=a.config,
                      rig=a.rig, arm=a.arm, rig_timeout_s=a.rig_timeout, quiet=a.quiet)


def main_for(name: str, argv: list[str] | None = None) -> None:
    """Entry point of ``python -m experiments.NAME``."""
    p = OneLineParser(prog=f"python -m experiments.{name}")
    add_run_arguments(p)
    run_experiment(name, options_from_args(p.parse_args(argv)))
