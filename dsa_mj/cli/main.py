"""The ``dsa-mj`` command line: run, reproduce, sweep, design, view, export, calibrate, rig; and
``python -m experiments.NAME`` (:func:`run_module`), which is ``dsa-mj run NAME`` under that name.

The options a command fills an options object with are declared once, in dsa_mj/cli/options.py
(run, reproduce), dsa_mj/cli/calibrate.py and dsa_mj/cli/emulate.py; the commands that drive a rig
share its groups. Each sub-command imports its implementation lazily, so ``dsa-mj design`` does not
load MuJoCo; the experiments' names come from the registry (experiments/registry.py) without
importing them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dsa_mj.runtime.servers import DEFAULT_WEB_HOST, DEFAULT_WEB_PORT


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dsa-mj`` console script; returns the exit code.

    User errors are one line on stderr and exit code 2 (dsa_mj/runtime/usererrors.py); SIGINT and
    SIGTERM end the whole command with 130 / 143 (dsa_mj/runtime/interrupts.py); a closed output pipe
    ends it quietly (dsa_mj/cli/entry.py, shared with :func:`run_module`)."""
    from dsa_mj.cli.entry import run_as_command

    return run_as_command("dsa-mj", _main, argv)


def run_module(name: str, argv: list[str] | None = None) -> int:
    """``python -m experiments.NAME [OPTIONS]``: ``dsa-mj run NAME [OPTIONS]`` under the program name
    "python -m experiments.NAME" (its usage and one-line messages), with the same options and exit
    codes (2 for a user error, in one line; 130 / 143 after SIGINT / SIGTERM; 0 quietly when the
    output pipe is closed); returns the exit code."""
    from dsa_mj.cli.entry import run_as_command

    prog = f"python -m experiments.{name}"
    return run_as_command(prog, _run_module, prog, name, argv)


def _run_module(prog: str, name: str, argv: list[str] | None) -> int:
    from dsa_mj.cli.options import ONE_RUN_OPTIONS, OneLineParser, add_options, options_from
    from experiments.common import RunOptions
    from experiments.run import run_command

    p = OneLineParser(prog=prog)
    add_options(p, RunOptions, ONE_RUN_OPTIONS)
    return run_command(name, options_from(RunOptions, p.parse_args(argv), ONE_RUN_OPTIONS))


def parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The ``dsa-mj`` parser, every sub-command's options on it, and the sub-commands' parsers by
    name ("run", ..., "rig emulate")."""
    from dsa_mj.cli.calibrate import DESCRIPTION, add_calibrate_options
    from dsa_mj.cli.check_host import CHECK_HOST_OPTIONS, CheckHostOptions
    from dsa_mj.cli.check_host import DESCRIPTION as CHECK_HOST_DESCRIPTION
    from dsa_mj.cli.emulate import EMULATOR_OPTIONS, EmulatorOptions
    from dsa_mj.cli.options import (
        CONTROLLER,
        LEARN_OPTIONS,
        ONE_RUN_OPTIONS,
        REPEAT_OPTIONS,
        RUN_OPTIONS,
        OneLineParser,
        add_options,
        config_file,
        output_file,
        output_folder,
        seed,
        web_port,
    )
    from experiments.common import RunOptions
    from experiments.registry import SUITE

    p = OneLineParser(prog="dsa-mj", description="MuJoCo testbed of the low-stiffness dual stage "
                                "actuator: run the paper's experiments, print the controller design, "
                                "open recordings, drive or emulate the lab rig.")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run one experiment (a paper figure or table)")
    r.add_argument("name", choices=SUITE.names())
    add_options(r, RunOptions, ONE_RUN_OPTIONS)

    rp = sub.add_parser("reproduce", help="run every experiment and print the paper-vs-simulation table")
    add_options(rp, RunOptions, RUN_OPTIONS)
    rp.add_argument("--seeds", type=seed, nargs="+", default=None,
                    help="seeds for the dynamic experiments' spread (default: --seed only)")

    from dsa_mj.sweep import SPEC_HELP  # light: the spec module loads numpy

    sw = sub.add_parser("sweep", help="many runs of one experiment over seeds and rig parameters (dask)",
                        description=SPEC_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("spec", type=Path, help="the sweep's specification, a TOML file (its keys above)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="a running dask scheduler")
    sw.add_argument("--out", type=output_folder, default=None,
                    help="results folder (default runs/sweeps/SPEC_STEM)")
    sw.add_argument("--retry-failed", action="store_true", help="run the tasks that failed earlier again")
    CONTROLLER.add_to(sw, None)

    from experiments.learn_options import DESCRIPTION as LEARN_DESCRIPTION
    from experiments.learn_options import REPEAT_DESCRIPTION, LearnOptions, MoveOptions

    ln = sub.add_parser("learn", help="learn a feedforward for one move by iterative learning control "
                        "(feedforward.npz for run --feedforward)", description=LEARN_DESCRIPTION)
    ln.add_argument("move", metavar="MOVE", help="tr1, tr2, or a move file (fastest_move's best_move.toml)")
    add_options(ln, LearnOptions, LEARN_OPTIONS)
    rpt = sub.add_parser("repeat", help="one move N times on the same rig: its repeatable and random parts",
                         description=REPEAT_DESCRIPTION)
    rpt.add_argument("move", metavar="MOVE", help="tr1, tr2, or a move file (fastest_move's best_move.toml)")
    add_options(rpt, MoveOptions, REPEAT_OPTIONS)

    d = sub.add_parser("design", help="print the controller design")
    d.add_argument("--json", action="store_true", help="machine-readable JSON")
    d.add_argument("--config", type=config_file, default=None, metavar="FILE",
                   help="design from this rig configuration (TOML, as for run) instead of models/dsa.xml")

    v = sub.add_parser("view", help="open a run folder's recording in the rerun viewer (--web: in a browser)")
    v.add_argument("run", type=Path, help="a run folder (RUN/recording.rrd) or an .rrd file")
    v.add_argument("--web", action="store_true",
                   help="serve the web viewer and print the URL to open (for a machine without a display); "
                        "runs until Ctrl-C")
    v.add_argument("--port", type=web_port, default=None, metavar="P",
                   help=f"with --web: the viewer page's port (default {DEFAULT_WEB_PORT}; its data on P + 1)")
    v.add_argument("--host", default=None, metavar="ADDR",
                   help=f"with --web: bind address (default {DEFAULT_WEB_HOST}, this machine: reach it over "
                        "ssh -L; 0.0.0.0 for every interface)")

    e = sub.add_parser("export", help="read a run's recording back into arrays",
                       description="The arrays in SI units (m, V, s). The recording holds the viewer's "
                                   "units (nm, um, mm, dB), so a value reads back close to what the run "
                                   "logged, not always bit for bit: within 2 ulp for the time signals, "
                                   "1e-14 relative for a series shown in dB (result.json keeps the exact "
                                   "figures).")
    e.add_argument("run", type=Path)
    e.add_argument("--format", choices=("npz", "csv"), default="npz")
    e.add_argument("--output", type=output_file, default=None)

    rig = sub.add_parser("rig", help="lab-rig tools")
    rig_sub = rig.add_subparsers(dest="rig_cmd", required=True)
    em = rig_sub.add_parser("emulate", help="serve the simulated rig behind the frame protocol")
    add_options(em, EmulatorOptions, EMULATOR_OPTIONS)
    kg = rig_sub.add_parser("keygen", help="make the rig link's key file (for the target and its hosts)")
    kg.add_argument("--key", type=Path, default=None, metavar="FILE",
                    help="where (default ~/.config/dsa-mj/rig.key)")
    kg.add_argument("--force", action="store_true", help="replace an existing key")
    ch = rig_sub.add_parser("check-host", help="can this host keep a 20 kHz loop? its real-time facts, a "
                            "loopback round-trip test, a one-line verdict",
                            description=CHECK_HOST_DESCRIPTION)
    add_options(ch, CheckHostOptions, CHECK_HOST_OPTIONS)

    cal = sub.add_parser("calibrate", help="identify a rig, fit its digital twin (calibrated.toml), check "
                         "the twin on Tr1 and Tr2", description=DESCRIPTION)
    add_calibrate_options(cal)
    return p, {"run": r, "reproduce": rp, "learn": ln, "repeat": rpt, "sweep": sw, "design": d, "view": v,
               "export": e, "rig emulate": em, "rig check-host": ch, "calibrate": cal}


def _main(argv: list[str] | None) -> int:
    from dsa_mj.cli.options import (
        LEARN_OPTIONS,
        ONE_RUN_OPTIONS,
        REPEAT_OPTIONS,
        RUN_OPTIONS,
        options_from,
    )
    from experiments.common import RunOptions

    p, commands = parser()
    a = p.parse_args(argv)
    if a.cmd == "run":
        from experiments.run import run_command

        return run_command(a.name, options_from(RunOptions, a, ONE_RUN_OPTIONS))
    if a.cmd == "learn":
        from dataclasses import replace

        from experiments.learn_options import LearnOptions
        from experiments.run import run_command

        return run_command("learn", replace(options_from(LearnOptions, a, LEARN_OPTIONS), move=a.move))
    if a.cmd == "repeat":
        from dataclasses import replace

        from experiments.learn_options import MoveOptions
        from experiments.run import run_command

        return run_command("repeat", replace(options_from(MoveOptions, a, REPEAT_OPTIONS), move=a.move))
    if a.cmd == "reproduce":
        from dsa_mj.cli.reproduce import reproduce

        return reproduce(options_from(RunOptions, a, RUN_OPTIONS), seeds=a.seeds)
    if a.cmd == "sweep":
        from dsa_mj.sweep.run import run_sweep

        if a.workers is not None and a.workers < 1:
            p.error(f"--workers must be >= 1, got {a.workers}")
        return run_sweep(a.spec, out=a.out, workers=a.workers, scheduler=a.scheduler,
                         retry_failed=a.retry_failed, controller=getattr(a, "controller", None))
    if a.cmd == "design":
        from dsa_mj.design import print_design
        from dsa_mj.params import load_rig_config

        print_design(as_json=a.json, params=load_rig_config(a.config).params,
                     source=None if a.config is None else str(a.config))
        return 0
    if a.cmd == "view":
        from dsa_mj.record import view

        if not a.web and (a.port is not None or a.host is not None):
            commands["view"].error("--port and --host go with --web")
        try:
            return view(a.run, web=a.web, port=a.port or DEFAULT_WEB_PORT, host=a.host or DEFAULT_WEB_HOST)
        except ValueError as e:  # a bad host or port
            print(f"dsa-mj view: {e}", file=sys.stderr)
            return 2
    if a.cmd == "export":
        from dsa_mj.record import export

        export(a.run, fmt=a.format, output=a.output)
        return 0
    if a.cmd == "calibrate":
        from dsa_mj.cli.calibrate import calibrate_options, run_calibration

        return run_calibration(calibrate_options(a))
    if a.cmd == "rig" and a.rig_cmd == "emulate":
        from dsa_mj.cli.emulate import EMULATOR_OPTIONS, EmulatorOptions, serve

        return serve(options_from(EmulatorOptions, a, EMULATOR_OPTIONS))
    if a.cmd == "rig" and a.rig_cmd == "keygen":
        from dsa_mj.cli.emulate import keygen

        return keygen(a.key, a.force)
    if a.cmd == "rig" and a.rig_cmd == "check-host":
        from dsa_mj.cli.check_host import CHECK_HOST_OPTIONS, CheckHostOptions, check_host

        return check_host(options_from(CheckHostOptions, a, CHECK_HOST_OPTIONS))
    p.error("unknown command")
    return 2

