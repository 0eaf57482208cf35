"""The recorder of one experiment run: a rerun recording stream, its runs, metadata and blueprint.

:class:`Recorder` opens the stream ("save" to RUN/recording.rrd, "spawn" to a live viewer, or
"off"), embeds the viewer blueprint (:mod:`dsa_mj.record.blueprints`, by layout name), logs the
run's metadata once (/meta/info, /meta/metadata) and hands out one
:class:`dsa_mj.record.writer.RunRecorder` per run prefix (:meth:`Recorder.run`). It is itself
the writer of the single run at the root. On closing (or leaving its ``with`` block) every run
is flushed and an exception is logged as the last event; if a run logged series its layout does
not show, the blueprint is sent again with a view of each (:func:`dsa_mj.record.blueprints.unshown_series`).
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import traceback
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import rerun as rr

from dsa_mj.record.blueprints import SINGLE_RUN_LAYOUTS, check_layout, unshown_series
from dsa_mj.record.blueprints import blueprint as build_blueprint
from dsa_mj.record.channels import (
    APPLICATION_PREFIX,
    CHANNELS,
    MODES,
    RECORDING_NAME,
    Layout,
    channel_info,
    check_name,
    normalise_prefix,
)
from dsa_mj.record.viewer import has_display
from dsa_mj.record.web import live_sinks
from dsa_mj.record.writer import FLUSH_TIMEOUT_S, RecordingError, RunRecorder, TickClock, strict_rerun
from dsa_mj.runtime.interrupts import shielded
from dsa_mj.runtime.provenance import to_jsonable
from dsa_mj.runtime.provenance import versions as installed_versions


# The rig's default rate, read where a recording is made without one.
def default_fs() -> float:
    """The rig's sampling frequency, Hz (models/dsa.xml)."""
    from dsa_mj.params import RigParams

    return RigParams.default().fs_hz


class Recorder(RunRecorder):
    """A rerun recording of one experiment run (and, with :meth:`run`, of several runs).

    path: the run folder (the recording is ``path/recording.rrd``) or an ``.rrd`` file.
    mode: "save" (write the file), "spawn" (stream to a live native viewer, and save if ``path``
        is given), "web" (stream to the web viewer's proxy at ``web_url``, e.g. a
        :class:`dsa_mj.record.web.LiveViewer`'s, and save if ``path`` is given) or "off" (same
        API, records nothing, costs a no-op call per tick).
    experiment, paper_figure, description, metadata, seed, versions: logged once as static
        metadata (``metadata`` is a JSON-able dict, e.g. the rig and design parameters).
    channels: the row layout of ``append`` (default :data:`CHANNELS`, SI units).
    fs: sampling frequency, Hz (default: the rig's, models/dsa.xml).
    flush_every: ticks per ``send_columns`` block (default: one simulated second).
    blueprint: the viewer layout by name (:data:`dsa_mj.record.blueprints.LAYOUTS`, or "generic").
        None: the generic layout; the experiment registry passes its declared layout.
    runs: run prefixes this recording will hold; the blueprint lays them out side by side.
        Default: none (a single run at the root).

    Use it as a context manager: on leaving, everything is flushed and an exception (including
    KeyboardInterrupt) is logged as the last event, so a run that fails half way still leaves a
    valid recording holding every tick up to the fault. Closing takes bounded time: a recording
    rerun cannot write (a full disk) raises :class:`dsa_mj.record.writer.RecordingError` within
    ``SINK_TIMEOUT_S`` instead of hanging (and so does opening it).
    """

    def __init__(self, path: Path | str | None, mode: str = "save", *, experiment: str,
                 paper_figure: str = "", description: str = "", metadata: Mapping[str, Any] | None = None,
                 channels: Sequence[str] = CHANNELS, fs: float | None = None, flush_every: int | None = None,
                 seed: int | None = None, runs: Sequence[str] | None = None,
                 groups: Mapping[str, Sequence[str]] | None = None, versions: Mapping[str, str] | None = None,
                 viewer_port: int = 9876, blueprint: str | None = None, web_url: str | None = None):
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} must be one of {', '.join(MODES)}")
        check_name("experiment", experiment)
        layout_name = None if blueprint is None else check_layout(blueprint)
        if mode == "save" and path is None:
            raise ValueError("mode 'save' needs a path (a run folder or an .rrd file)")
        if mode == "web" and not web_url:
            raise ValueError("mode 'web' needs web_url, the web viewer's gRPC proxy "
                             "(rerun+http://HOST:PORT/proxy; dsa_mj.record.web.LiveViewer starts one)")
        clock = TickClock(default_fs() if fs is None else fs)
        flush_every = round(clock.fs) if flush_every is None else flush_every
        layout = Layout.of(channels, groups)
        self.mode = mode
        self.experiment = experiment
        self.runs = tuple(normalise_prefix(p) for p in (runs or ()))
        if layout_name in SINGLE_RUN_LAYOUTS and len(self.runs) > 1:
            raise ValueError(f"blueprint layout {layout_name!r} lays out one run, got {len(self.runs)}: "
                             f"{', '.join(r.strip('/') for r in self.runs)}")
        self.blueprint = layout_name  #: the viewer layout's name (None: generic)
        self.path: Path | None = None
        self._groups = groups
        self._children: dict[str, RunRecorder] = {}
        self._closed_all = False
        self._stuck = False  #: a rerun call on the sinks did not return (:meth:`_bounded`)
        stream = None
        if mode != "off":
            if mode == "spawn" and not has_display():
                raise RuntimeError("mode 'spawn' needs a display (DISPLAY / WAYLAND_DISPLAY unset): use "
                                   "mode 'save' and open the file with `dsa-mj view RUN` or "
                                   "`rerun --serve-web RUN/recording.rrd`")
            if path is not None:
                path = Path(path)
                self.path = path if path.suffix == ".rrd" else path / RECORDING_NAME
                self.path.parent.mkdir(parents=True, exist_ok=True)
            stream = rr.RecordingStream(f"{APPLICATION_PREFIX}-{experiment}", recording_id=uuid.uuid4())
            if not stream.is_enabled():
                raise RuntimeError("rerun logging is disabled (RERUN environment variable); "
                                   "unset it or use mode 'off'")
            view = build_blueprint(layout_name, self.runs, layout.channels, groups)
            with strict_rerun(), self._write_errors():
                if mode == "save":  # bounded: rerun's save never returns if the disk is full
                    self._bounded(lambda: stream.save(self.path, default_blueprint=view), "opening it")
                elif mode == "web":
                    sinks = live_sinks(web_url, self.path)
                    self._bounded(lambda: stream.set_sinks(*sinks, default_blueprint=view), "opening it")
                else:
                    rr.spawn(port=viewer_port, connect=False, recording=stream)
                    sinks = [rr.GrpcSink(f"rerun+http://127.0.0.1:{viewer_port}/proxy")]
                    if self.path is not None:
                        sinks.append(rr.FileSink(self.path))
                    self._bounded(lambda: stream.set_sinks(*sinks, default_blueprint=view), "opening it")
                stream.send_recording_name(experiment)
        super().__init__(stream, "", layout, clock, flush_every, eager_static=not self.runs)
        if stream is not None:
            self._log_info(paper_figure, description, dict(metadata or {}), seed,
                           dict(versions) if versions is not None else installed_versions())

    def _log_info(self, paper_figure: str, description: str, metadata: dict[str, Any], seed: int | None,
                  versions: dict[str, str]) -> None:
        info = {"experiment": self.experiment, "paper_figure": paper_figure, "description": description,
                "seed": seed, "fs_hz": self.clock.fs, "runs": [p.strip("/") for p in self.runs],
                "versions": versions, "metadata": metadata}
        units = "\n".join(f"| {c} | {channel_info(c).display_unit} | {channel_info(c).unit} | "
                          f"{channel_info(c).doc} |" for c in self.channels)
        text = (f"# {self.experiment}\n\n**Reproduces:** {paper_figure or '-'}\n\n{description}\n\n"
                f"seed: {seed}, fs: {self.clock.fs:g} Hz, time: `sim_time` = tick / fs\n\n"
                "Shown in the units below; `dsa-mj export` gives SI values.\n\n"
                f"| channel | shown in | SI unit | meaning |\n|---|---|---|---|\n{units}\n\n"
                "## Versions and parameters\n\n```json\n"
                f"{json.dumps(to_jsonable(info), indent=2)}\n```\n")
        with strict_rerun():
            self.stream.log("/meta/info", rr.TextDocument(text, media_type="text/markdown"), static=True)
            self.stream.log("/meta/metadata", rr.TextDocument(json.dumps(to_jsonable(info)),
                                                               media_type="text/plain"), static=True)
        self.stream.flush(timeout_sec=0.0)  # to the file first (see RunRecorder._log_static)

    def run(self, prefix: str, channels: Sequence[str] | None = None) -> RunRecorder:
        """The writer of the run ``prefix`` (e.g. "smc"): the same API, entities under /prefix/."""
        p = normalise_prefix(prefix)
        if not p:
            return self
        if p in self._children:
            return self._children[p]
        if self.stream is not None and p not in self.runs:
            declared = ", ".join(r.strip("/") for r in self.runs) or "none"
            raise ValueError(f"run '{prefix}' is not declared for {self.experiment} (declared: {declared}); "
                             "pass runs=(...) to Recorder so the blueprint lays it out")
        layout = self.layout if channels is None else Layout.of(channels, self._groups)
        child = RunRecorder(self.stream, p, layout, self.clock, self.flush_every)
        self._children[p] = child
        return child

    def close(self, error: BaseException | None = None) -> None:
        """Flush every run; log ``error`` (if any) as the last event; finish the file."""
        if self._closed_all:
            return
        self._closed_all = True
        if self.stream is None:
            self.closed = True
            return
        runs: list[RunRecorder] = [self, *self._children.values()]
        open_runs = [r for r in runs if not r.closed]
        failure: BaseException | None = None
        for r in open_runs:
            try:
                RunRecorder.close(r)
            except BaseException as e:  # keep closing the others; report the first
                failure = failure or e
        try:
            self._lay_out_unshown_series(runs)
            if error is not None:
                text = describe_error(error)
                level = "WARN" if isinstance(error, KeyboardInterrupt) else "CRITICAL"
                targets = [r for r in open_runs if r.last_tick is not None] or [self]
                for r in targets:
                    r.log_event(r.last_tick if r.last_tick is not None else 0, text, level)
            try:
                with strict_rerun():  # bounded: a full disk must not hang it
                    self._bounded(lambda: self.stream.flush(timeout_sec=FLUSH_TIMEOUT_S), "writing it")
            except RuntimeError as e:  # a live viewer that went away must not fail the run
                if self.mode not in ("spawn", "web"):
                    raise self._write_error(e) from None
                print(f"rerun: live viewer unreachable ({e}); the saved file is unaffected", file=sys.stderr)
        finally:
            if not self._stuck:
                try:
                    self._bounded(self.stream.disconnect, "closing it")
                except RecordingError as e:
                    failure = failure or e
        if failure is not None and error is None:
            raise self._write_error(failure) if isinstance(failure, RuntimeError) else failure

    def _write_error(self, error: BaseException) -> RecordingError:
        """The one-line error of a recording rerun could not write (``error``: rerun's)."""
        if isinstance(error, RecordingError):
            return error
        text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        return RecordingError(f"{self._where}: {text} (is the disk full?)", error)

    def _bounded(self, call, what: str) -> None:
        """``call()`` (a rerun call that may wait on a sink: opening, flushing, closing the
        recording) in bounded time: in a thread of its own, waited for at most
        ``SINK_TIMEOUT_S``; past that, a :class:`RecordingError` (the thread is left behind, a
        daemon, and rerun's exit handler no longer waits for the stream). Its exception, if any,
        is raised here."""
        if self._stuck:
            raise RecordingError(f"{self._where}: rerun stopped answering (is the disk full?)")
        raised: list[BaseException] = []

        def run() -> None:
            try:
                call()
            except BaseException as e:
                raised.append(e)

        worker = threading.Thread(target=run, name="rerun-sink", daemon=True)
        worker.start()
        worker.join(SINK_TIMEOUT_S)
        if worker.is_alive():
            self._stuck = True
            rr.unregister_shutdown()  # else the process would hang at its exit, flushing this stream
            raise RecordingError(f"{self._where}: rerun did not finish {what} within {SINK_TIMEOUT_S:g} s "
                                 "(is the disk full?)")
        if raised:
            raise raised[0]

    @property
    def _where(self) -> str:
        return self.path.name if self.path is not None else "the recording"

    @contextlib.contextmanager
    def _write_errors(self):
        """rerun's RuntimeError of a sink that cannot write, as a :class:`RecordingError`."""
        try:
            yield
        except RuntimeError as e:
            raise self._write_error(e) from None

    def _lay_out_unshown_series(self, runs: list[RunRecorder]) -> None:
        """Send the blueprint again, with a view per series (titled with its units) for the series
        logged that no view of the layout shows (every series of the generic layout), and one per
        signal a controller recorded of its own (a "controller" tab)."""
        logged = {r.prefix: r.series for r in runs if r.series}
        own = {r.prefix: r.controller_signals for r in runs if r.controller_signals}
        channels = self.layout.channels
        if not own and (not logged or not unshown_series(self.blueprint, self.runs, logged, channels,
                                                         self._groups)):
            return
        view = build_blueprint(self.blueprint, self.runs, channels, self._groups, series=logged,
                               controller=own)
        with strict_rerun():
            self.stream.send_blueprint(view, make_active=True, make_default=True)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        with shielded():  # SIGINT / SIGTERM must not cut the flush short: every tick stays
            self.close(exc)
        return False


#: how long a rerun call that waits on the recording's sinks (opening, flushing, closing it) may
#: take, s: rerun's own save and close never return when the disk is full
SINK_TIMEOUT_S = 10.0


def describe_error(error: BaseException) -> str:
    """'Type: message (at file:line)' of an exception, for the event log."""
    text = "".join(traceback.format_exception_only(type(error), error)).strip()
    frames = traceback.extract_tb(error.__traceback__) if error.__traceback__ else []
    if frames:
        f = frames[-1]
        text += f" (at {Path(f.filename).name}:{f.lineno} in {f.name})"
    return text
