"""``dsa-mj calibrate``: identify a rig through its interface, fit its digital twin, check the twin.

    dsa-mj calibrate --rig HOST:PORT --arm [--out DIR] [--plan short|full] [--m-f-kg M] [--seed N]
                     [--twin-trials N]
                     [--rerun off|save|web [--web-port P] [--web-host ADDR] [--keep-serving]]
    dsa-mj calibrate --config FILE [...]     # no rig: a simulated rig built from FILE (the "unknown rig")

It is a command, not a paper experiment; the arrows point one way: calibrate -> identification ->
loop. In order, with progress lines on stderr:

1. **Identification** (:func:`dsa_mj.identification.sequence.identify_rig`): the closed-loop fine
   FRF, the fine loop's sensitivity, the coarse FRF sliding and at rest, both actuators at 0 V, the
   friction out and back along the rail, breakaway starts. Bounded: the plan's rig time is checked
   against the envelope before the first move; every move inside the envelope's travel (the paper's
   0-100 mm), speed (0.06 m/s), force (120 N) and |x_f - x_c| (0.5 mm), guarded while it runs, the
   rig supervised (hw.safety) and left disarmed at 0 V. Ctrl-C ends it keeping every measurement.
2. **Fit** (:func:`dsa_mj.twin.calibrate.calibrate`): ``calibrated.toml`` (every line "identified" or
   "prior: why"; ``--config`` reads it) and ``friction_map.npz`` (the friction measured along the
   rail, named by the TOML). A sequence that stopped writes ``partial.toml`` instead.
3. **Twin check** (:func:`dsa_mj.twin.check.twin_check`): Tr1 and Tr2 ``--twin-trials`` times each
   on the rig (the simulated rig: trial j of its seed) and on the calibrated twin, with the same DSA
   controller designed from the calibrated parameters; one table of the means (printed and in
   result.json), one recording with the runs side by side (layout "twin_check"), and the repeatable
   part of r - x_f the twin does not reproduce as a lens force ``unexplained_tr1.npz``,
   ``unexplained_tr2.npz`` that a configuration's ``[disturbance]`` table replays, written only where
   replaying it brings the twin closer to the rig (the summary says "replay kept" or "replay
   rejected" with the figures).

Everything is written into a staging folder (dsa_mj/runtime/runfolder.py, as for an experiment's
run: ``DIR/calibrate.lock`` held meanwhile), ``result.json`` last, whatever ended the command; a
completed calibration then replaces ``DIR/calibrate/`` (see :data:`FILES`), any other (stopped,
interrupted, failed) is set aside as ``DIR/calibrate.stopped`` (``.interrupted``, ``.failed``),
marked PARTIAL, and ``DIR/calibrate/`` keeps the previous complete calibration, so ``--config
DIR/calibrate/calibrated.toml`` never reads a calibration that did not complete. A second
calibrate into the same DIR is refused in one line. Exit codes: 0 done; 1 the rig stopped it (did
not answer, did not arm, tripped, hit a limit): the reason in one line, every measurement so far
kept; 2 the command line is wrong (no ``--arm`` with ``--rig``, a bad ``--config``/``--prior``, a
plan beyond the envelope, a folder in use): one line, nothing sent, nothing kept; 130 / 143
interrupted (Ctrl-C / SIGTERM), everything so far kept. Any other error: result.json says
"status": "failed" with its "error" line, and the traceback follows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dsa_mj.cli.options import (
    ARM,
    OUT,
    QUIET,
    RIG,
    RIG_KEY,
    RIG_TIMEOUT,
    SEED,
    WEB_OPTIONS,
    Option,
    add_options,
    config_file,
    options_from,
    positive_kg,
    twin_trial_count,
)
from dsa_mj.runtime.files import atomic_write_json
from dsa_mj.runtime.interrupts import exit_code_for, requested_signal
from dsa_mj.runtime.runfolder import RunFolder
from dsa_mj.runtime.usererrors import is_user_error, one_line
from dsa_mj.twin import DEFAULT_TWIN_TRIALS
from experiments.common import CommandOptions

#: the calibration's folder in DIR (a RunFolder: DIR/calibrate, replaced only by a complete one)
FOLDER = "calibrate"
#: result.json's ``status`` of a calibration that ran to its end
COMPLETED = "completed"
#: what DIR/calibrate/ holds, by key of result.json's ``files``
FILES = {"result": "result.json", "calibrated": "calibrated.toml", "partial": "partial.toml",
         "friction_map": "friction_map.npz", "records": "records.npz", "recording": "recording.rrd"}
#: the twin's own random draws (floor, noise) are not the rig's: its seed is the command's plus this
TWIN_SEED_OFFSET = 100
#: the twin check's record per plan: (start of the move t0, record after the move's end), s
TWIN_HORIZON_S = {"full": (0.5, 1.0), "short": (0.05, 0.25)}
EXIT_OK, EXIT_STOPPED, EXIT_USAGE = 0, 1, 2  # and 130 / 143 after SIGINT / SIGTERM
TWIN_SIDES = ("rig", "twin", "replay")  #: the runs of each twin-check move (dsa_mj.twin.check.twin_check)


@dataclass
class CalibrateOptions(CommandOptions):
    """The command's options (SI units): the rig, seed, output folder, recording of every command that
    drives a rig (:class:`experiments.common.CommandOptions`), and these."""

    config: Path | None = None  #: the simulated rig (no ``rig``); default models/dsa.xml
    prior: Path | None = None  #: what the host assumes of the rig; default models/dsa.xml
    m_f_kg: float | None = None
    m_c_kg: float | None = None
    plan: str = "full"
    twin: bool = True
    twin_trials: int = DEFAULT_TWIN_TRIALS  #: the twin check's moves per trajectory on the rig and the twin


#: calibrate's own options; ``--config`` and ``--rerun`` mean here what they say, not what run's do
SIMULATED_RIG = Option("--config", "config", "no lab rig: calibrate a simulated rig built from this "
                       "configuration", type=config_file, metavar="FILE")
PRIOR = Option("--prior", "prior", "what the host assumes of the rig: limits, masses, start values "
               "(default models/dsa.xml)", type=config_file, metavar="FILE")
M_F = Option("--m-f-kg", "m_f_kg", "the fine moving mass m_f, kg (default the prior's, 0.7 g; the FRF shows "
             "only k/m_f, K_af/m_f)", type=positive_kg, metavar="M")
M_C = Option("--m-c-kg", "m_c_kg", "the coarse moving mass m_c, kg (default the prior's, 8.5 kg)",
             type=positive_kg, metavar="M")
PLAN = Option("--plan", "plan", "full (default, ~25 s of rig time) or short (~13 s, fewer periods, for "
              "tests)", choices=("short", "full"))
NO_TWIN = Option("--no-twin", "twin", "skip the Tr1/Tr2 twin check", action="store_false")
TWIN_TRIALS = Option("--twin-trials", "twin_trials", "the twin check's moves of Tr1 and of Tr2 on the rig, "
                     "averaged against as many trials of the twin (at least 2; default {default})",
                     type=twin_trial_count, metavar="N")
TWIN_RERUN = Option("--rerun", "rerun", "the twin check's recording: save (default), web (also streamed to a "
                    "web viewer served while the command runs; the URL is printed), or off",
                    choices=("off", "save", "web"))
CALIBRATE_OPTIONS = (RIG, SIMULATED_RIG, ARM, PRIOR, OUT, SEED, M_F, M_C, PLAN, RIG_TIMEOUT, RIG_KEY,
                     NO_TWIN, TWIN_TRIALS, TWIN_RERUN, *WEB_OPTIONS, QUIET)
#: ``dsa-mj calibrate --help``'s description: what the shared options' help leaves to the command
DESCRIPTION = ("Identify a rig, fit its digital twin (calibrated.toml) and check the twin on Tr1 and Tr2: "
               "a lab rig (--rig HOST:PORT, which needs --arm: identifying it moves it) or, without --rig, "
               "a simulated rig built from --config (default models/dsa.xml). Everything goes to "
               "OUT/calibrate/.")


def add_calibrate_options(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``dsa-mj calibrate`` (--rig or --config, not both); read them with
    :func:`calibrate_options`."""
    add_options(p, CalibrateOptions, CALIBRATE_OPTIONS, exclusive=(RIG, SIMULATED_RIG))
    return p


def calibrate_options(a: argparse.Namespace) -> CalibrateOptions:
    return options_from(CalibrateOptions, a, CALIBRATE_OPTIONS)


class RigUnderCalibration:
    """The rig calibrated: a fresh connection per use (``make()``), and what it is (``description``).

    A lab rig is ``hw.driver.UdpRig`` behind ``hw.safety.SupervisedRig`` with the prior as the host's
    assumptions; the simulated one a seeded ``Plant`` of ``--config`` (the host reads only its
    interface: dsa_mj.identification.session.RigView). Both from
    :meth:`experiments.rigs.RigOptions.make_rig`."""

    def __init__(self, opts: CalibrateOptions, prior):
        from dsa_mj.params import RigParams

        self.opts = opts
        if opts.rig:
            self.params = prior
            self.description = f"lab rig at {opts.rig}"
        else:
            self.params = RigParams.from_toml(opts.config) if opts.config else RigParams.default()
            self.description = (f"simulated rig from {opts.config}" if opts.config else
                                "simulated rig (models/dsa.xml)") + f", seed {opts.seed}"

    def make(self, trial: int = 0):
        """A fresh rig; the simulated one at ``trial`` (a lab rig's every move is a trial of its own)."""
        return self.opts.make_rig(self.params, self.opts.seed, trial)


@dataclass
class CalibrationRun:
    """One command's state, written to result.json whatever ended it."""

    opts: CalibrateOptions
    folder: Path
    target: RigUnderCalibration
    t0: float = field(default_factory=time.perf_counter)
    ident: Any = None
    cal: Any = None
    checks: dict[str, Any] = field(default_factory=dict)
    stopped: str | None = None
    interrupted: bool = False
    files: dict[str, str] = field(default_factory=dict)
    bar: Any = None  #: a dsa_mj.runtime.progress.Progress over the rig time, while the moves run
    failed: str | None = None  #: the one line of an error that ended the command

    def progress(self, message: str) -> None:
        """A line on stderr, "[calibrate  12.3 s] message" (above the bar on a terminal)."""
        text = f"[calibrate {time.perf_counter() - self.t0:6.1f} s] {message}"
        if self.bar is not None:
            self.bar.line(text)
        elif not self.opts.quiet:
            print(text, file=sys.stderr, flush=True)

    def start_bar(self, total_s: float) -> None:
        """The bar over ``total_s`` of rig time (a terminal only: on a pipe the lines are as
        before); closed by :meth:`close_bar`."""
        from dsa_mj.runtime.progress import Progress

        self.bar = Progress(total_s, "s of rig time", label="rig time", quiet=self.opts.quiet,
                            plain_counts=False)

    def close_bar(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            print(text, flush=True)


def run_calibration(opts: CalibrateOptions, target: RigUnderCalibration | None = None) -> int:
    """The command (module docstring); returns its exit code. ``target``: the rig (default from opts)."""
    from dsa_mj.params import RigParams

    opts.require_arm("calibrate", "identifying a lab rig moves it")
    prior = RigParams.from_toml(opts.prior) if opts.prior else RigParams.default()
    target = target or RigUnderCalibration(opts, prior)
    from experiments.run import live_viewer

    # --rerun web: the viewer is up from the start (the twin check's runs appear as each one ends) and,
    # with --keep-serving, serves on after the folder is committed (as a run's: experiments/run.py)
    with live_viewer(opts, Path(opts.out) / FOLDER) as opts:
        with RunFolder(opts.out, FOLDER) as staging:  # locked; DIR/calibrate replaced only when complete
            run = CalibrationRun(opts, staging.path, target)
            try:
                _calibrate(run, prior)
            except BaseException as e:
                if isinstance(e, SystemExit) or is_user_error(e):  # refused before any move: nothing to keep
                    staging.discard()
                    raise
                _keep(run, staging)  # a bug: set aside as DIR/calibrate.failed, the traceback follows
                raise
            kept = _keep(run, staging)
    if not opts.quiet:  # the summary and the verdict, from what result.json holds
        from dsa_mj.cli.calibrate_report import summary

        print(summary(json.loads((kept / FILES["result"]).read_text())), flush=True)
    if run.interrupted:  # 130 / 143 after the signal that stopped it
        return exit_code_for(requested_signal() or signal.SIGINT)
    if run.stopped:
        print(f"dsa-mj calibrate: stopped: {run.stopped} (every measurement so far is in {kept}; "
              f"{staging.target} is unchanged)", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


def _calibrate(run: CalibrationRun, prior) -> None:
    """Identify, fit and check the twin into ``run.folder`` (the staging folder), result.json last
    whatever ended it."""
    refused = False
    try:
        _identify(run, prior)
        if run.stopped is None and run.opts.twin:
            _twin(run)
    except KeyboardInterrupt:
        run.interrupted, run.stopped = True, run.stopped or "interrupted"
    except BaseException as e:  # a bug or a rig fault: result.json says so, then it propagates
        refused = isinstance(e, SystemExit) or is_user_error(e)  # e.g. a plan beyond the envelope
        if not refused:
            run.failed = one_line(e) or type(e).__name__
        raise
    finally:
        run.close_bar()
        if not refused:
            _finish(run)


def _keep(run: CalibrationRun, staging: RunFolder) -> Path:
    """A completed calibration replaces DIR/calibrate; any other is set aside as
    DIR/calibrate.STATUS (interrupted, stopped, failed; marked PARTIAL), DIR/calibrate untouched.
    Where it is now."""
    status = _status(run)
    if status == COMPLETED:
        path = staging.commit()
    else:
        why = run.failed or run.stopped
        path = staging.set_aside(status, f"calibrate {status}: {why}; it never replaced {staging.target}, "
                                         "which holds the previous complete calibration")
    run.say(f"wrote {path / FILES['result']} ({status}; {time.perf_counter() - run.t0:.1f} s)")
    return path


def _status(run: CalibrationRun) -> str:
    """result.json's ``status``: interrupted, failed, stopped or completed."""
    return ("interrupted" if run.interrupted else "failed" if run.failed else "stopped" if run.stopped
            else COMPLETED)


def _identify(run: CalibrationRun, prior) -> None:
    from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
    from dsa_mj.identification.session import Envelope
    from dsa_mj.loop import StopReason
    from dsa_mj.twin.calibrate import calibrate

    opts = run.opts
    plan = IdentificationPlan.short() if opts.plan == "short" else IdentificationPlan.full()
    run.progress(f"identifying the {run.target.description} ({opts.plan} plan)")
    rig = run.target.make()
    ident_s = plan.rig_time_s(Envelope(), rig.fs)  # an upper bound: the bar may end a little short
    if opts.twin:
        t0, rest = TWIN_HORIZON_S[opts.plan]
        twin_s = opts.twin_trials * sum(traj.t_end_s + rest for traj in _twin_trajectories(t0))
    else:
        twin_s = 0.0
    run.start_bar(ident_s + twin_s)
    try:
        ident = identify_rig(rig, prior, plan, m_f_kg=opts.m_f_kg, m_c_kg=opts.m_c_kg, arm=True,
                             progress=run.progress, on_move=run.bar.update_to)
    except ValueError as e:  # a plan beyond the envelope: refused before any move
        raise SystemExit(f"calibrate: {e}") from None
    run.bar.update_to(ident_s)
    run.ident = ident
    run.files["records"] = ident.save_records(run.folder / FILES["records"]).name
    run.stopped = ident.stopped
    run.interrupted = any(r.reason == StopReason.INTERRUPTED.value for r in ident.records) or (
        ident.stopped == StopReason.INTERRUPTED.value)
    run.cal = cal = calibrate(ident)
    header = (f"dsa-mj calibrate: {run.target.description}; {opts.plan} plan; "
              f"{ident.rig_time_s:.1f} s of rig time in {len(ident.records)} moves")
    if ident.stopped:
        note = f"{header}\nPARTIAL: the sequence stopped: {ident.stopped}"
        run.files["partial"] = cal.write(run.folder, note, FILES["partial"]).name
    else:
        run.files["calibrated"] = cal.write(run.folder, header, FILES["calibrated"]).name
    if cal.friction_map is not None:
        run.files["friction_map"] = FILES["friction_map"]


def _twin_trajectories(t0_s: float) -> tuple:
    """The twin check's moves: Tr1 and Tr2 starting at ``t0_s``."""
    from dsa_mj.trajectory.moves import tr1, tr2

    return tr1(t0_s), tr2(t0_s)


def _twin(run: CalibrationRun) -> None:
    from dsa_mj.cli.calibrate_report import format_twin_table

    t0, rest = TWIN_HORIZON_S[run.opts.plan]
    try:
        with _twin_recorder(run) as rec:
            _twin_moves(run, rec, t0, rest)
    finally:  # also after Ctrl-C: the recording holds the moves checked so far
        if run.opts.rerun != "off" and run.checks:
            run.files["recording"] = FILES["recording"]
    run.close_bar()  # the table follows on stdout
    run.say(format_twin_table(run.checks))


def _twin_moves(run: CalibrationRun, rec, t0: float, rest: float) -> None:
    """Tr1 then Tr2: each on the rig, on the twin and replayed; its runs into ``rec`` (a Recorder
    or None) as soon as the check is done."""
    import numpy as np

    from dsa_mj.identification.session import SequenceStopped
    from dsa_mj.loop import StopReason
    from dsa_mj.twin.check import RUN_SIGNALS, twin_check

    for traj in _twin_trajectories(t0):
        name = traj.name.lower()
        trials = run.opts.twin_trials
        run.progress(f"twin check {traj.name}: {trials} moves on the rig, then {trials} trials on the twin "
                     "(measured process sensitivity), the replay judged on fresh trials")
        try:
            run.checks[name] = twin_check(run.target.make, run.cal.params, traj, traj.t_end_s + rest,
                                          run.folder, seed=run.opts.seed + TWIN_SEED_OFFSET, arm=True,
                                          trials=trials, progress=run.progress)
        except SequenceStopped as e:  # the rig stopped the move, or Ctrl-C ("<move>: interrupted")
            run.stopped = f"twin check: {e}"
            run.interrupted = f": {StopReason.INTERRUPTED.value}" in str(e)
            return
        run.progress(f"twin check {traj.name}: {run.checks[name].replay_verdict}")
        if run.checks[name].file is not None:
            run.files[f"unexplained_{name}"] = run.checks[name].file.name
        if rec is not None:
            for side, sig in run.checks[name].signals.items():
                rec.run(f"{name}_{side}").append_block(0, np.column_stack([sig[c] for c in RUN_SIGNALS]))
        if run.bar is not None:
            run.bar.update(run.opts.twin_trials * (traj.t_end_s + rest))


@contextlib.contextmanager
def _twin_recorder(run: CalibrationRun):
    """The twin check's recording (recording.rrd; with --rerun web streamed to the live viewer too):
    runs MOVE_rig, MOVE_twin, MOVE_replay side by side (layout "twin_check"); None with --rerun off."""
    if run.opts.rerun == "off":
        yield None
        return
    from dsa_mj.record import Recorder
    from dsa_mj.runtime.provenance import versions
    from dsa_mj.twin.check import RUN_SIGNALS

    runs = tuple(f"{traj.name.lower()}_{side}" for traj in _twin_trajectories(0.0) for side in TWIN_SIDES)
    meta = {"rig": run.target.description, "calibrated": run.cal.params.to_dict()}
    mode = "web" if run.opts.rerun == "web" else "save"
    with Recorder(run.folder, mode, experiment="calibrate", paper_figure="-", web_url=run.opts.web_url,
                  description="twin check: Tr1 and Tr2 on the rig and on its calibrated twin", metadata=meta,
                  channels=RUN_SIGNALS, fs=run.cal.params.fs_hz, seed=run.opts.seed, runs=runs,
                  blueprint="twin_check", versions=versions()) as rec:
        yield rec


def _finish(run: CalibrationRun) -> None:
    """Write the recording and result.json (last), whatever ended the command."""
    from dsa_mj.cli import calibrate_report as report
    from dsa_mj.runtime.provenance import to_jsonable, versions

    ident, cal, opts = run.ident, run.cal, run.opts
    status = _status(run)
    out = {
        "command": "calibrate",
        "rig": run.target.description,
        "prior": str(opts.prior) if opts.prior else "models/dsa.xml",
        "plan": opts.plan, "seed": opts.seed, "twin_seed": opts.seed + TWIN_SEED_OFFSET,
        "twin_trials": opts.twin_trials,
        "status": status, "stopped": run.stopped, "error": run.failed,
        "versions": versions(),
        "wall_time_s": time.perf_counter() - run.t0,
        "rig_time_s": ident.rig_time_s if ident is not None else 0.0,
        "sim": {
            "estimates": cal.estimates if cal is not None else {},
            "kept": cal.kept if cal is not None else {},
            "notes": cal.notes if cal is not None else [],
            "adequacy": report.adequacy_summary(ident) if ident is not None else [],
            "inadequate": cal.inadequate if cal is not None else {},
            "identification": report.identification_summary(ident) if ident is not None else None,
            "twin": {"table": report.twin_rows(run.checks), "agreement": report.twin_agreement(run.checks),
                     **{m: report.twin_summary(c) for m, c in run.checks.items()}},
            "design": report.design_changes(cal.prior, cal.params) if cal is not None else [],
        },
        "records": {"file": run.files.get("records"),
                    "moves": report.records_summary(ident) if ident is not None else []},
        "files": run.files,
    }
    atomic_write_json(run.folder / FILES["result"], to_jsonable(out))
