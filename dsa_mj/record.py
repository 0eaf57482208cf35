"""Rerun recordings of 20 kHz runs: a cheap per-tick buffer, paper-figure blueprints, read-back.

The loop calls ``rec.append(tick, row)`` once per controller tick. ``append`` only keeps a
reference to the row tuple (about 0.25 us, see benchmarks/bench_record.py); every
``flush_every`` ticks the block is converted to an (N, k) array and sent with ``send_columns``,
one entity per group of channels, so the memory held is bounded by one block however long the
run. Time is the integer tick: the ``tick``
sequence column and ``sim_time`` = tick / fs as integer nanoseconds (never an accumulated or
rounded float).

Entity layout of one run (``prefix`` "" for a single run, e.g. "/smc" and "/leadlag" when one
recording holds several runs, see :meth:`Recorder.run`)::

    {prefix}/signals/position        r, r_c, x_f_meas, x_f, x_c, xhat_c   (m)
    {prefix}/signals/error           e = r - x_f_meas                      (m)
    {prefix}/signals/relative        rel = x_f - x_c                       (m)
    {prefix}/signals/inputs          u_f, u_c                              (V)
    {prefix}/signals/smc             sigma                                 (S x_a, see CHANNEL_INFO)
    {prefix}/signals/estimate_error  xhat_c - x_c (derived at flush)       (m)
    {prefix}/status                  lock_f, supervisor_ok                 (1 = true)
    {prefix}/events                  TextLog: faults ("end stop", "lock loss", "NaN", exceptions)
    {prefix}/series/NAME/COLUMN      BarChart of non-time arrays (PSD, histogram, FRF)
    {prefix}/meta/layout             JSON: channels, units, entities, series (what read-back uses)
    /meta/info                       Markdown: experiment, paper figure, seed, versions, parameters

Series names the blueprints expect (experiments log them with :meth:`RunRecorder.log_series`):
``frf_uf_xf``, ``frf_uf_xc``, ``frf_uc_xf``, ``frf_uc_xc`` (Fig. 4 (a)-(d)); ``psd`` (Figs. 5, 16);
``breakaway`` (Fig. 6); ``open_loop`` (Fig. 7); ``sensitivity`` (Fig. 8); ``sliding_response``
(Fig. 10); ``switching`` (Fig. 11). Rerun 0.41 has no x-y line view, so these show as bar charts
with the abscissa in x units; the matplotlib figures stay the reference for those panels.

This module never imports mujoco.
"""

from __future__ import annotations

import functools
import importlib.metadata
import importlib.util
import itertools
import json
import math
import os
import platform
import re
import subprocess
import sys
import traceback
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.error_utils import catch_and_log_exceptions

from dsa_mj.loop import SIGNALS

RECORDING_NAME = "recording.rrd"
MODES = ("save", "spawn", "off")
LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")
LAYOUT_FORMAT = 1
APPLICATION_PREFIX = "dsa-mj"


@dataclass(frozen=True)
class ChannelInfo:
    """How a channel is shown and what it means."""

    unit: str
    label: str
    doc: str


CHANNELS = SIGNALS  # what the 20 kHz loop produces per tick (dsa_mj.loop), in its order

CHANNEL_INFO: dict[str, ChannelInfo] = {
    "r": ChannelInfo("m", "r", "reference of the DSA position"),
    "r_c": ChannelInfo("m", "r_c", "coarse reference, Sec. 4.4"),
    "x_f_meas": ChannelInfo("m", "x_f (interferometer)", "control interferometer reading of x_f, Sec. 2"),
    "x_f": ChannelInfo("m", "x_f (true)", "true fine position (simulation truth)"),
    "x_c": ChannelInfo("m", "x_c", "coarse position, evaluation interferometer"),
    "xhat_c": ChannelInfo("m", "xhat_c", "Kalman estimate of x_c, Sec. 4.1"),
    "e": ChannelInfo("m", "r - x_f", "DSA position error, measured"),
    "rel": ChannelInfo("m", "x_f - x_c", "relative distance between the actuators (two interferometers)"),
    "u_f": ChannelInfo("V", "u_f", "fine input held over the tick"),
    "u_c": ChannelInfo("V", "u_c", "coarse input held over the tick"),
    "sigma": ChannelInfo("-", "sigma", "sliding variable S x_a of (19); k_sw2 sigma is in V, (24)"),
    "lock_f": ChannelInfo("1", "lock_f", "control interferometer locked (1) or lost (0)"),
    "supervisor_ok": ChannelInfo("1", "supervisor_ok", "safety supervisor not tripped (1)"),
}

# Entity (relative to the run prefix) -> the channels it holds, in this order.
GROUPS: dict[str, tuple[str, ...]] = {
    "signals/position": ("r", "r_c", "x_f_meas", "x_f", "x_c", "xhat_c"),
    "signals/error": ("e",),
    "signals/relative": ("rel",),
    "signals/inputs": ("u_f", "u_c"),
    "signals/smc": ("sigma",),
    "status": ("lock_f", "supervisor_ok"),
}
# Derived entities: the difference a - b of two channels, computed at flush (Fig. 15(c)-(f)).
DERIVED: dict[str, tuple[str, str]] = {"signals/estimate_error": ("xhat_c", "x_c")}
# Held (zero-order hold) or boolean signals are drawn as steps.
STEP_ENTITIES = ("signals/inputs", "status")

# Runs that one recording of these experiments holds (prefixes; Fig. 13 and Fig. 14 columns).
EXPERIMENT_RUNS: dict[str, tuple[str, ...]] = {
    "control_comparison": ("smc", "leadlag"),
    "fast_positioning": ("tr1", "tr2"),
}
RUN_LABELS = {"smc": "SMC", "leadlag": "lead-lag", "tr1": "Tr1", "tr2": "Tr2"}

# Magnified y ranges of the paper's panels, m (view settings only, the user can zoom out):
# Fig. 14(e)(f) show the approach to Table 2's +-30 / +-10 nm bands, (g)(h) the +-2.5 nm pp static
# error, Fig. 15(e)(f) the (sub-)micrometre static estimation error.
ERROR_ZOOM_M = 50e-9
ERROR_FINE_ZOOM_M = 5e-9
ESTIMATE_ZOOM_M = 2e-6

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{kind} {name!r} must be an identifier (letters, digits, '_')")
    return name


def _strict():
    """Rerun's own strict context: a wrong rerun call raises instead of dropping data with a warning."""
    return catch_and_log_exceptions(context="dsa_mj.record", strict=True)


# --------------------------------------------------------------------------------------------
# Layout: which channel goes into which entity
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """Where a run's channels live: entities (relative paths) with their column indices."""

    channels: tuple[str, ...]
    entities: dict[str, tuple[str, ...]]
    derived: dict[str, tuple[str, str]]

    @classmethod
    def of(cls, channels: Sequence[str], groups: Mapping[str, Sequence[str]] | None = None) -> Layout:
        """Group ``channels`` by ``groups`` (default :data:`GROUPS`); others get signals/NAME."""
        channels = tuple(channels)
        if not channels:
            raise ValueError("a recorder needs at least one channel")
        for c in channels:
            _check_name("channel", c)
        dup = sorted({c for c in channels if channels.count(c) > 1})
        if dup:
            raise ValueError(f"duplicate channels: {', '.join(dup)}")
        groups = GROUPS if groups is None else groups
        entities: dict[str, tuple[str, ...]] = {}
        placed: set[str] = set()
        for entity, members in groups.items():
            present = tuple(c for c in members if c in channels and c not in placed)
            if present:
                entities[entity] = present
                placed.update(present)
        for c in channels:
            if c not in placed:
                entities[f"signals/{c}"] = (c,)
        derived = {e: ab for e, ab in DERIVED.items() if ab[0] in channels and ab[1] in channels}
        return cls(channels, entities, derived)

    def columns(self, entity: str) -> np.ndarray:
        """Column indices (into a row of ``channels``) of an entity's channels."""
        return np.array([self.channels.index(c) for c in self.entities[entity]], dtype=np.intp)

    def visible_mask(self, entity: str, show: Sequence[str]) -> list[bool] | None:
        """visible_series of ``entity`` showing only ``show``; None if the entity is absent."""
        members = self.entities.get(entity)
        if members is None or not any(c in show for c in members):
            return None
        return [c in show for c in members]


def _units(channels: Sequence[str]) -> dict[str, str]:
    return {c: CHANNEL_INFO[c].unit if c in CHANNEL_INFO else "" for c in channels}


def _label(channel: str) -> str:
    info = CHANNEL_INFO.get(channel)
    return f"{info.label} [{info.unit}]" if info else channel


def _run_label(prefix: str) -> str:
    name = prefix.strip("/")
    return RUN_LABELS.get(name, name)


def _normalise_prefix(prefix: str) -> str:
    name = prefix.strip("/")
    if not name:
        return ""
    _check_name("run prefix", name)
    return "/" + name


# --------------------------------------------------------------------------------------------
# Time: integer tick -> integer nanoseconds
# --------------------------------------------------------------------------------------------


class TickClock:
    """sim_time = tick / fs as integer nanoseconds, computed from the integer tick.

    Exact when fs is an integer that divides 1e9 (20 kHz: 50 000 ns per tick); rounded to the
    nearest nanosecond otherwise.
    """

    def __init__(self, fs: float):
        fs = float(fs)
        if not math.isfinite(fs) or fs <= 0:
            raise ValueError(f"fs must be a positive finite sampling frequency in Hz, got {fs!r}")
        self.fs = fs
        self._fs_int = int(fs) if fs.is_integer() else None
        self._ns_per_tick = (10**9 // self._fs_int
                             if self._fs_int is not None and 10**9 % self._fs_int == 0 else None)

    def ns(self, ticks: np.ndarray) -> np.ndarray:
        """int64 nanoseconds of int64 ``ticks`` (shape (N,))."""
        if self._ns_per_tick is not None:
            return ticks * self._ns_per_tick
        if self._fs_int is not None:
            if ticks.size and np.abs(ticks).max() > (2**63 - 1) // 10**9 - 1:
                raise OverflowError("tick too large for integer-nanosecond time")
            return (ticks * 10**9 + self._fs_int // 2) // self._fs_int
        return np.rint(ticks * (1e9 / self.fs)).astype(np.int64)


def _time_columns(ticks: np.ndarray, ns: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn("tick", sequence=ticks),
            rr.TimeColumn("sim_time", duration=ns.astype("timedelta64[ns]"))]


# --------------------------------------------------------------------------------------------
# One run: the buffer and its flushes
# --------------------------------------------------------------------------------------------


class RunRecorder:
    """The buffered writer of one run (entity prefix). Get one from :meth:`Recorder.run`.

    ``append(tick, row)``: ``row`` is a tuple of floats in the order of ``channels`` (SI units,
    see :data:`CHANNEL_INFO`); ``tick`` an int, strictly increasing. The tuple (or namedtuple) is
    kept by reference until the next flush, which is why it must be a tuple (immutable).
    """

    def __init__(self, stream: rr.RecordingStream | None, prefix: str, layout: Layout,
                 clock: TickClock, flush_every: int, eager_static: bool = True):
        if isinstance(flush_every, bool) or not isinstance(flush_every, int) or flush_every < 1:
            raise ValueError(f"flush_every must be a positive number of ticks, got {flush_every!r}")
        self._stream = stream
        self.prefix = prefix
        self.layout = layout
        self.channels = layout.channels
        self.clock = clock
        self.flush_every = flush_every
        self._k = len(layout.channels)
        self._rows: list[tuple[float, ...]] = []
        self._ticks: list[int] = []
        self._rows_append = self._rows.append
        self._ticks_append = self._ticks.append
        self._columns = [(f"{prefix}/{e}", layout.columns(e)) for e in layout.entities]
        ch = layout.channels
        self._derived = [(f"{prefix}/{e}", ch.index(a), ch.index(b)) for e, (a, b) in layout.derived.items()]
        self._series: dict[str, dict[str, Any]] = {}
        self.last_tick: int | None = None  #: last tick sent to the recording
        self.ticks_recorded = 0  #: ticks sent to the recording so far
        self.closed = False
        self._static_done = False
        if stream is None:
            self.append = self._append_off  # type: ignore[method-assign]
        elif eager_static:
            self._log_static()

    # -- the hot path ------------------------------------------------------------------------
    def append(self, tick: int, row: tuple[float, ...]) -> None:
        """Record one tick (values in the order of ``channels``); flushes every ``flush_every``."""
        if not isinstance(row, tuple) or len(row) != self._k:
            raise self._row_error(row)
        self._rows_append(row)
        self._ticks_append(tick)
        if len(self._ticks) >= self.flush_every:
            self.flush()

    def _append_off(self, tick: int, row: tuple[float, ...]) -> None:
        pass

    def _append_closed(self, tick: int, row: tuple[float, ...]) -> None:
        raise RuntimeError(f"run '{self.prefix or '/'}' of the recorder is closed")

    def _row_error(self, row: Any) -> Exception:
        if not isinstance(row, tuple):
            return TypeError(f"row must be a tuple (kept until the next flush), got {type(row).__name__}")
        return ValueError(f"row has {len(row)} values, expected {self._k}: {', '.join(self.channels)}")

    @property
    def buffered(self) -> int:
        """Ticks held in the buffer, not yet sent (at most ``flush_every``)."""
        return len(self._ticks)

    # -- flushing ----------------------------------------------------------------------------
    def flush(self) -> None:
        """Send the buffered ticks to the recording (one ``send_columns`` per entity)."""
        if self._stream is None:
            return
        if self.closed:
            raise RuntimeError(f"run '{self.prefix or '/'}' of the recorder is closed")
        # An interrupt between the two appends leaves one row more than ticks: drop it.
        n = min(len(self._rows), len(self._ticks))
        if n == 0:
            self._rows.clear()
            self._ticks.clear()
            return
        rows, tick_list = self._rows[:n], self._ticks[:n]
        self._rows.clear()
        self._ticks.clear()
        self._log_static()
        try:
            ticks, values = self._convert(rows, tick_list)
        except (TypeError, ValueError) as err:
            self.log_event(tick_list[0] if isinstance(tick_list[0], int) else 0,
                           f"recording error, {n} ticks dropped: {err}", "ERROR")
            raise
        indexes = _time_columns(ticks, self.clock.ns(ticks))
        sends = [(path, values[:, cols]) for path, cols in self._columns]
        sends += [(path, values[:, a] - values[:, b]) for path, a, b in self._derived]
        self._send_all(sends, indexes)
        self.last_tick = int(ticks[-1])
        self.ticks_recorded += n

    def append_block(self, tick0: int, values: np.ndarray) -> None:
        """Record ticks tick0 .. tick0 + N - 1 at once: ``values`` (N, k) in the order of ``channels``.

        For a caller that already holds its ticks as an array (the 20 kHz loop converts its rows
        once per block for its own result): the same recording as N ``append`` calls, without a
        second conversion. Rows appended before are flushed first.
        """
        if self._stream is None:
            return
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != self._k:
            raise ValueError(f"append_block: values must have shape (N, {self._k}), got {values.shape}")
        if not len(values):
            return
        self.flush()
        ticks = np.arange(tick0, tick0 + len(values), dtype=np.int64)
        if self.last_tick is not None and ticks[0] <= self.last_tick:
            raise ValueError(f"ticks must increase: tick {ticks[0]} follows {self.last_tick}")
        self._log_static()
        indexes = _time_columns(ticks, self.clock.ns(ticks))
        sends = [(path, values[:, cols]) for path, cols in self._columns]
        sends += [(path, values[:, a] - values[:, b]) for path, a, b in self._derived]
        self._send_all(sends, indexes)
        self.last_tick = int(ticks[-1])
        self.ticks_recorded += len(values)

    def _convert(self, rows: list[tuple[float, ...]], tick_list: list[int]) -> tuple[np.ndarray, np.ndarray]:
        ticks = np.array(tick_list)
        if ticks.dtype.kind not in "iu":
            bad = next(t for t in tick_list if not isinstance(t, (int, np.integer)) or isinstance(t, bool))
            raise TypeError(f"tick must be an int, got {bad!r}")
        ticks = ticks.astype(np.int64)
        steps = np.diff(ticks)
        if steps.size and steps.min() <= 0:
            i = int(np.argmax(steps <= 0))
            raise ValueError(f"ticks must increase: tick {ticks[i + 1]} follows {ticks[i]}")
        if self.last_tick is not None and ticks[0] <= self.last_tick:
            raise ValueError(f"ticks must increase: tick {ticks[0]} follows {self.last_tick}")
        k = self._k
        try:
            values = np.fromiter(itertools.chain.from_iterable(rows), np.float64, count=len(rows) * k)
        except (TypeError, ValueError):
            self._name_non_number(rows, tick_list)
            raise
        values = values.reshape(len(rows), k)
        nan = np.isnan(values)
        for j in np.flatnonzero(nan.any(axis=0)):  # numpy reads None as NaN; NaN is data, None a bug
            for i in np.flatnonzero(nan[:, j]).tolist():
                if rows[i][j] is None:
                    raise TypeError(f"tick {tick_list[i]}: channel {self.channels[j]} = None is not a number")
        return ticks, values

    def _name_non_number(self, rows: list[tuple[float, ...]], tick_list: list[int]) -> None:
        for t, row in zip(tick_list, rows, strict=True):
            for name, v in zip(self.channels, row, strict=True):
                try:
                    float(v)
                except (TypeError, ValueError):
                    raise TypeError(f"tick {t}: channel {name} = {v!r} is not a number") from None

    def _send_all(self, sends: list[tuple[str, np.ndarray]], indexes: list[rr.TimeColumn]) -> None:
        """Send every entity's block; if interrupted, still send the rest so all hold the same ticks."""
        pending = list(sends)
        try:
            while pending:
                path, block = pending[0]
                self._send(path, block, indexes)
                pending.pop(0)
        except BaseException:
            for path, block in pending[1:]:
                try:
                    self._send(path, block, indexes)
                except Exception:  # the original error is the one to report
                    break
            raise

    def _send(self, path: str, block: np.ndarray, indexes: list[rr.TimeColumn]) -> None:
        with _strict():
            self._stream.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=block))

    # -- static description ------------------------------------------------------------------
    def _log_static(self) -> None:
        """Series names and the layout document, once (a declared but unused run writes nothing)."""
        if self._static_done:
            return
        self._static_done = True
        with _strict():
            run = _run_label(self.prefix)
            for entity, members in self.layout.entities.items():
                names = [f"{run}: {_label(c)}" if run else _label(c) for c in members]
                style = {"interpolation_mode": "StepAfter"} if entity in STEP_ENTITIES else {}
                self._stream.log(f"{self.prefix}/{entity}", rr.SeriesLines(names=names, **style), static=True)
            for entity, (a, b) in self.layout.derived.items():
                label = f"{CHANNEL_INFO[a].label} - {CHANNEL_INFO[b].label} [{CHANNEL_INFO[a].unit}]"
                self._stream.log(f"{self.prefix}/{entity}",
                                 rr.SeriesLines(names=[f"{run}: {label}" if run else label]), static=True)
        self._log_layout()

    def _log_layout(self) -> None:
        doc = {
            "format": LAYOUT_FORMAT,
            "prefix": self.prefix,
            "fs_hz": self.clock.fs,
            "channels": list(self.channels),
            "units": _units(self.channels),
            "entities": {e: list(m) for e, m in self.layout.entities.items()},
            "derived": {e: list(ab) for e, ab in self.layout.derived.items()},
            "series": self._series,
        }
        with _strict():
            self._stream.log(f"{self.prefix}/meta/layout",
                             rr.TextDocument(json.dumps(doc, indent=1), media_type="text/plain"), static=True)

    # -- events and extra arrays -------------------------------------------------------------
    def log_event(self, tick: int, text: str, level: str = "WARN") -> None:
        """A fault or note at ``tick`` (e.g. "end stop", "lock loss", "NaN"); level in :data:`LEVELS`."""
        level = str(level).upper()
        if level not in LEVELS:
            raise ValueError(f"level {level!r} must be one of {', '.join(LEVELS)}")
        if isinstance(tick, bool) or not isinstance(tick, (int, np.integer)):
            raise TypeError(f"tick must be an int, got {tick!r}")
        if self._stream is None:
            return
        self._log_static()
        ticks = np.array([tick], dtype=np.int64)
        with _strict():
            self._stream.send_columns(f"{self.prefix}/events",
                                      indexes=_time_columns(ticks, self.clock.ns(ticks)),
                                      columns=rr.TextLog.columns(text=[str(text)], level=[level]))

    def log_series(self, name: str, x: Any, y: Any, names: Sequence[str] | None = None, *,
                   x_label: str = "x", x_unit: str = "", y_unit: str = "") -> None:
        """Log non-time arrays (a PSD, a histogram, an FRF) as bar charts under series/NAME.

        x: shape (N,), the abscissa (e.g. Hz, N); y: shape (N,) or (N, m), one column per name.
        Read back by :func:`read_recording` as ``series/NAME/x`` and ``series/NAME/<name>``.
        """
        _check_name("series", name)
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"series '{name}': x must be a non-empty 1-D array, got shape {x.shape}")
        if y.ndim == 1:
            y = y[:, None]
        if y.ndim != 2 or y.shape[0] != x.size:
            raise ValueError(f"series '{name}': y must have shape ({x.size},) or ({x.size}, m), "
                             f"got {y.shape}")
        names = tuple(names) if names is not None else (("y",) if y.shape[1] == 1 else
                                                         tuple(f"y{j}" for j in range(y.shape[1])))
        if len(names) != y.shape[1]:
            raise ValueError(f"series '{name}': {len(names)} names for {y.shape[1]} columns")
        for n in (*names, x_label):
            _check_name(f"series '{name}' column", n)
        if self._stream is None:
            return
        self._log_static()
        steps = np.diff(x)
        widths = np.append(steps, steps[-1]) if steps.size and steps.min() > 0 else None
        with _strict():
            for j, col in enumerate(names):
                self._stream.log(f"{self.prefix}/series/{name}/{col}",
                                 rr.BarChart(y[:, j], abscissa=x, widths=widths), static=True)
        self._series[name] = {"names": list(names), "x_label": x_label, "x_unit": x_unit, "y_unit": y_unit}
        self._log_layout()

    def close(self) -> None:
        """Flush what is buffered; the run accepts no more ticks."""
        if self.closed or self._stream is None:
            self.closed = True
            return
        try:
            self.flush()
        finally:
            self.closed = True
            self.append = self._append_closed  # type: ignore[method-assign]


# --------------------------------------------------------------------------------------------
# The recorder: one recording stream, its runs, metadata and blueprint
# --------------------------------------------------------------------------------------------


def _versions() -> dict[str, str]:
    return dict(_installed_versions())


@functools.cache  # importlib.metadata reads every installed distribution: ~30 ms a call
def _installed_versions() -> tuple[tuple[str, str], ...]:
    out = {"python": platform.python_version()}
    for dist in ("rerun-sdk", "numpy", "mujoco", "scipy", "control", "filterpy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "missing"
    return tuple(out.items())


def _has_display() -> bool:
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@functools.cache  # parses models/dsa.xml
def _default_fs() -> float:
    from dsa_mj.params import RigParams

    return RigParams.default().fs_hz


class Recorder(RunRecorder):
    """A rerun recording of one experiment run (and, with :meth:`run`, of several runs).

    path: the run folder (the recording is ``path/recording.rrd``) or an ``.rrd`` file.
    mode: "save" (write the file), "spawn" (stream to a live viewer, and save if ``path`` is
        given) or "off" (same API, records nothing, costs a no-op call per tick).
    experiment, paper_figure, description, metadata, seed, versions: logged once as static
        metadata (``metadata`` is a JSON-able dict, e.g. the rig and design parameters).
    channels: the row layout of ``append`` (default :data:`CHANNELS`, SI units).
    fs: sampling frequency, Hz (default: the rig's, models/dsa.xml).
    flush_every: ticks per ``send_columns`` block (default: one simulated second).
    runs: run prefixes this recording will hold (default :data:`EXPERIMENT_RUNS` for the
        experiment); the blueprint lays them out side by side.

    Use it as a context manager: on leaving, everything is flushed and an exception (including
    KeyboardInterrupt) is logged as the last event, so a run that fails half way still leaves a
    valid recording holding every tick up to the fault.
    """

    def __init__(self, path: Path | str | None, mode: str = "save", *, experiment: str,
                 paper_figure: str = "", description: str = "", metadata: Mapping[str, Any] | None = None,
                 channels: Sequence[str] = CHANNELS, fs: float | None = None, flush_every: int | None = None,
                 seed: int | None = None, runs: Sequence[str] | None = None,
                 groups: Mapping[str, Sequence[str]] | None = None, versions: Mapping[str, str] | None = None,
                 viewer_port: int = 9876):
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} must be one of {', '.join(MODES)}")
        _check_name("experiment", experiment)
        if mode == "save" and path is None:
            raise ValueError("mode 'save' needs a path (a run folder or an .rrd file)")
        clock = TickClock(_default_fs() if fs is None else fs)
        flush_every = round(clock.fs) if flush_every is None else flush_every
        layout = Layout.of(channels, groups)
        self.mode = mode
        self.experiment = experiment
        self.runs = tuple(_normalise_prefix(p) for p in (EXPERIMENT_RUNS.get(experiment, ()) if runs is None
                                                         else runs))
        self.path: Path | None = None
        self._groups = groups
        self._children: dict[str, RunRecorder] = {}
        self._closed_all = False
        stream = None
        if mode != "off":
            if mode == "spawn" and not _has_display():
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
            blueprint = blueprint_for(experiment, runs=self.runs, channels=layout.channels, groups=groups)
            with _strict():
                if mode == "save":
                    stream.save(self.path, default_blueprint=blueprint)
                else:
                    rr.spawn(port=viewer_port, connect=False, recording=stream)
                    sinks = [rr.GrpcSink(f"rerun+http://127.0.0.1:{viewer_port}/proxy")]
                    if self.path is not None:
                        sinks.append(rr.FileSink(self.path))
                    stream.set_sinks(*sinks, default_blueprint=blueprint)
                stream.send_recording_name(experiment)
        super().__init__(stream, "", layout, clock, flush_every, eager_static=not self.runs)
        if stream is not None:
            self._log_info(paper_figure, description, dict(metadata or {}), seed,
                           dict(versions) if versions is not None else _versions())

    def _log_info(self, paper_figure: str, description: str, metadata: dict[str, Any], seed: int | None,
                  versions: dict[str, str]) -> None:
        info = {"experiment": self.experiment, "paper_figure": paper_figure, "description": description,
                "seed": seed, "fs_hz": self.clock.fs, "runs": [p.strip("/") for p in self.runs],
                "versions": versions, "metadata": metadata}
        units = "\n".join(f"| {c} | {CHANNEL_INFO[c].unit if c in CHANNEL_INFO else ''} | "
                          f"{CHANNEL_INFO[c].doc if c in CHANNEL_INFO else ''} |" for c in self.channels)
        text = (f"# {self.experiment}\n\n**Reproduces:** {paper_figure or '-'}\n\n{description}\n\n"
                f"seed: {seed}, fs: {self.clock.fs:g} Hz, time: `sim_time` = tick / fs\n\n"
                f"| channel | unit | meaning |\n|---|---|---|\n{units}\n\n"
                "## Versions and parameters\n\n```json\n"
                f"{json.dumps(info, indent=2, default=_json_default)}\n```\n")
        with _strict():
            self._stream.log("/meta/info", rr.TextDocument(text, media_type="text/markdown"), static=True)
            self._stream.log("/meta/metadata", rr.TextDocument(json.dumps(info, default=_json_default),
                                                               media_type="text/plain"), static=True)

    def run(self, prefix: str, channels: Sequence[str] | None = None) -> RunRecorder:
        """The writer of the run ``prefix`` (e.g. "smc"): the same API, entities under /prefix/."""
        p = _normalise_prefix(prefix)
        if not p:
            return self
        if p in self._children:
            return self._children[p]
        if self._stream is not None and p not in self.runs:
            declared = ", ".join(r.strip("/") for r in self.runs) or "none"
            raise ValueError(f"run '{prefix}' is not declared for {self.experiment} (declared: {declared}); "
                             "pass runs=(...) to Recorder so the blueprint lays it out")
        layout = self.layout if channels is None else Layout.of(channels, self._groups)
        child = RunRecorder(self._stream, p, layout, self.clock, self.flush_every)
        self._children[p] = child
        return child

    def close(self, error: BaseException | None = None) -> None:
        """Flush every run; log ``error`` (if any) as the last event; finish the file."""
        if self._closed_all:
            return
        self._closed_all = True
        if self._stream is None:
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
            if error is not None:
                text = _describe(error)
                level = "WARN" if isinstance(error, KeyboardInterrupt) else "CRITICAL"
                targets = [r for r in open_runs if r.last_tick is not None] or [self]
                for r in targets:
                    r.log_event(r.last_tick if r.last_tick is not None else 0, text, level)
            try:
                with _strict():
                    self._stream.flush()
            except RuntimeError as e:  # a live viewer that went away must not fail the run
                if self.mode != "spawn":
                    raise
                print(f"rerun: live viewer unreachable ({e}); the saved file is unaffected", file=sys.stderr)
        finally:
            self._stream.disconnect()
        if failure is not None and error is None:
            raise failure

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(exc)
        return False


def _describe(error: BaseException) -> str:
    """'Type: message (at file:line)' of an exception, for the event log."""
    text = "".join(traceback.format_exception_only(type(error), error)).strip()
    frames = traceback.extract_tb(error.__traceback__) if error.__traceback__ else []
    if frames:
        f = frames[-1]
        text += f" (at {Path(f.filename).name}:{f.lineno} in {f.name})"
    return text


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "__dataclass_fields__"):
        import dataclasses

        return dataclasses.asdict(x)
    return repr(x)


# --------------------------------------------------------------------------------------------
# Blueprints laid out like the paper's figures
# --------------------------------------------------------------------------------------------


class _Panels:
    """View factory for one run prefix."""

    def __init__(self, prefix: str, layout: Layout):
        self.p = prefix
        self.layout = layout
        self.run = _run_label(prefix)

    def title(self, text: str) -> str:
        return f"{text} ({self.run})" if self.run else text

    def ts(self, entity: str, name: str, show: Sequence[str] | None = None,
           zoom: float | None = None) -> rrb.TimeSeriesView:
        origin = f"{self.p}/{entity}"
        overrides = None
        if show is not None:
            mask = self.layout.visible_mask(entity, show)
            if mask is not None and not all(mask):
                overrides = {origin: rr.SeriesLines.from_fields(visible_series=mask).visualizer()}
        axis = rrb.ScalarAxis(range=(-zoom, zoom)) if zoom else None
        return rrb.TimeSeriesView(origin=origin, name=self.title(name), overrides=overrides, axis_y=axis)

    def bars(self, series: str, name: str) -> rrb.BarChartView:
        return rrb.BarChartView(origin=f"{self.p}/series/{series}", name=self.title(name))

    def signals(self) -> rrb.Vertical:
        """Every time signal of the run, one panel per entity."""
        views = [self.ts(e, f"{e.split('/')[-1]} [{_entity_unit(self.layout, e)}]")
                 for e in self.layout.entities]
        views += [self.ts(e, f"{e.split('/')[-1]} [m]") for e in self.layout.derived]
        return rrb.Vertical(*views, name=self.title("signals"))


def _entity_unit(layout: Layout, entity: str) -> str:
    units = {CHANNEL_INFO[c].unit for c in layout.entities[entity] if c in CHANNEL_INFO}
    return units.pop() if len(units) == 1 else "-"


def _info(prefixes: Sequence[str]) -> rrb.Horizontal:
    events = rrb.TextLogView(origin="/", contents=[f"{p}/events" for p in prefixes], name="events")
    return rrb.Horizontal(rrb.TextDocumentView(origin="/meta/info", name="run info"), events, name="info")


def _fig13(panels: list[_Panels]) -> list[Any]:
    a = panels[0]
    err = [p.ts("signals/error", f"Fig. 13({'bc'[i] if i < 2 else '-'}) position error r - x_f [m]")
           for i, p in enumerate(panels)]
    rel = rrb.TimeSeriesView(origin="/", contents=[f"{p.p}/signals/relative" for p in panels],
                             name="Fig. 13(d) x_f - x_c (two interferometers) [m]")
    fig = rrb.Vertical(a.ts("signals/position", "Fig. 13(a) reference r [m]", show=("r",)),
                       rrb.Horizontal(*err), rel, name="Fig. 13")
    return [fig]


def _fig14_16(panels: list[_Panels]) -> list[Any]:
    letters = "abcdefghijkl"
    two = len(panels) == 2

    def tag(fig: int, row: int, col: int) -> str:
        return f"Fig. {fig}({letters[2 * row + col]})" if two else f"Fig. {fig}"

    cols14, cols15 = [], []
    for c, p in enumerate(panels):
        cols14.append(rrb.Vertical(
            p.ts("signals/position", f"{tag(14, 0, c)} reference r [m]", show=("r",)),
            p.ts("signals/error", f"{tag(14, 1, c)} r - x_f [m]"),
            p.ts("signals/error", f"{tag(14, 2, c)} r - x_f, magnified [m]", zoom=ERROR_ZOOM_M),
            p.ts("signals/error", f"{tag(14, 3, c)} r - x_f, magnified [m]", zoom=ERROR_FINE_ZOOM_M),
            p.ts("signals/relative", f"{tag(14, 4, c)} x_f - x_c [m]"),
            p.ts("signals/inputs", f"{tag(14, 5, c)} coarse input u_c [V]", show=("u_c",)),
            name=p.run or "run"))
        cols15.append(rrb.Vertical(
            p.ts("signals/position", f"{tag(15, 0, c)} xhat_c and x_c [m]", show=("x_c", "xhat_c")),
            p.ts("signals/estimate_error", f"{tag(15, 1, c)} xhat_c - x_c [m]"),
            p.ts("signals/estimate_error", f"{tag(15, 2, c)} xhat_c - x_c, magnified [m]",
                 zoom=ESTIMATE_ZOOM_M),
            name=p.run or "run"))
    psd = rrb.BarChartView(origin="/", contents=[f"{p.p}/series/psd/**" for p in panels],
                           name="Fig. 16 PSD of r - x_f, 1.1-1.8 s")
    return [rrb.Horizontal(*cols14, name="Fig. 14"), rrb.Horizontal(*cols15, name="Fig. 15"), psd]


def _fig4(p: _Panels) -> list[Any]:
    grid = rrb.Grid(p.bars("frf_uf_xf", "Fig. 4(a) u_f -> x_f"), p.bars("frf_uf_xc", "Fig. 4(b) u_f -> x_c"),
                    p.bars("frf_uc_xf", "Fig. 4(c) u_c -> x_f"), p.bars("frf_uc_xc", "Fig. 4(d) u_c -> x_c"),
                    grid_columns=2, name="Fig. 4")
    return [grid, p.signals()]


def _fig5(p: _Panels) -> list[Any]:
    x_f = p.ts("signals/position", "Fig. 5(a) x_f, actuators off [m]", show=("x_f_meas", "x_f"))
    return [rrb.Vertical(x_f, p.bars("psd", "Fig. 5(b) PSD of x_f"), name="Fig. 5"), p.signals()]


def _fig6(p: _Panels) -> list[Any]:
    return [p.bars("breakaway", "Fig. 6 breakaway friction histogram"), p.signals()]


def _fig7_8(p: _Panels) -> list[Any]:
    return [rrb.Horizontal(p.bars("open_loop", "Fig. 7 open loop of the fine actuation"),
                           p.bars("sensitivity", "Fig. 8 sensitivity of the fine actuation"),
                           name="Figs. 7, 8"),
            rrb.Vertical(p.ts("signals/error", "position error r - x_f [m]"),
                         p.ts("signals/inputs", "fine input u_f [V]", show=("u_f",)), name="time domain"),
            p.signals()]


def _fig10_11(p: _Panels) -> list[Any]:
    return [rrb.Horizontal(p.bars("sliding_response", "Fig. 10 response in the sliding mode"),
                           p.bars("switching", "Fig. 11 switching control u_sw(sigma)"), name="Figs. 10, 11"),
            rrb.Vertical(p.ts("signals/position", "r_c and x_c [m]", show=("r_c", "x_c")),
                         p.ts("signals/smc", "sliding variable sigma"),
                         p.ts("signals/inputs", "coarse input u_c [V]", show=("u_c",)), name="time domain"),
            p.signals()]


_SINGLE = {"frequency_response": _fig4, "floor_disturbance": _fig5, "friction": _fig6, "fine_loop": _fig7_8,
           "sliding_mode": _fig10_11}
_MULTI = {"control_comparison": _fig13, "fast_positioning": _fig14_16, "fastest_move": _fig14_16}
BLUEPRINT_EXPERIMENTS = (*_SINGLE, *_MULTI)


def blueprint_for(experiment: str, *, runs: Sequence[str] | None = None, channels: Sequence[str] = CHANNELS,
                  groups: Mapping[str, Sequence[str]] | None = None) -> rrb.Blueprint:
    """The viewer layout of ``experiment``, laid out like its paper figure.

    runs: run prefixes (default :data:`EXPERIMENT_RUNS`; none = a single run at the root).
    Experiments not in :data:`BLUEPRINT_EXPERIMENTS` get the generic layout (every signal,
    series, events, run info).
    """
    layout = Layout.of(channels, groups)
    prefixes = [_normalise_prefix(r) for r in (EXPERIMENT_RUNS.get(experiment, ()) if runs is None else runs)]
    prefixes = prefixes or [""]
    panels = [_Panels(p, layout) for p in prefixes]
    if experiment in _MULTI:
        tabs = _MULTI[experiment](panels)
        tabs += [rrb.Tabs(*[p.signals() for p in panels], name="signals")]
    elif experiment in _SINGLE and len(panels) == 1:
        tabs = _SINGLE[experiment](panels[0])
    else:
        tabs = [rrb.Horizontal(*[p.signals() for p in panels], name="signals"),
                rrb.BarChartView(origin="/", contents=[f"{p.p}/series/**" for p in panels], name="series")]
    tabs.append(_info(prefixes))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="sim_time"), collapse_panels=False)


# --------------------------------------------------------------------------------------------
# Reading back, export, viewer
# --------------------------------------------------------------------------------------------


def recording_path(run: Path | str) -> Path:
    """RUN/recording.rrd for a run folder, or the given .rrd file; raises if it does not exist."""
    run = Path(run)
    path = run if run.suffix == ".rrd" else run / RECORDING_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path} (run the experiment with --rerun save)")
    return path


@dataclass(frozen=True)
class Event:
    """One entry of a run's event log."""

    run: str
    tick: int
    sim_time_s: float
    level: str
    text: str


def _scan(path: Path) -> tuple[dict[str, pa.RecordBatch], dict[str, list[pa.RecordBatch]]]:
    """Static chunks (the last one per entity wins) and temporal chunks, by entity path."""
    static: dict[str, pa.RecordBatch] = {}
    temporal: dict[str, list[pa.RecordBatch]] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        if chunk.is_static:
            static[chunk.entity_path] = rb
        else:
            temporal.setdefault(chunk.entity_path, []).append(rb)
    return static, temporal


def _text(rb: pa.RecordBatch) -> str:
    return rb.column("TextDocument:text").to_pylist()[-1][0]


def _layouts(static: dict[str, pa.RecordBatch]) -> list[dict[str, Any]]:
    out = []
    for entity, rb in static.items():
        if entity.endswith("/meta/layout"):
            doc = json.loads(_text(rb))
            if doc.get("format") != LAYOUT_FORMAT:
                raise ValueError(f"{entity}: layout format {doc.get('format')} is not {LAYOUT_FORMAT}")
            out.append(doc)
    if not out and "/meta/metadata" not in static:
        raise ValueError("not a dsa-mj recording (no /meta/metadata or meta/layout entity)")
    return sorted(out, key=lambda d: d["prefix"])


def _key(prefix: str, name: str) -> str:
    return f"{prefix.strip('/')}/{name}" if prefix else name


def _column(batches: list[pa.RecordBatch], name: str) -> pa.Array:
    return pa.concat_arrays([rb.column(name) for rb in batches])


def _read_entity(batches: list[pa.RecordBatch], width: int, entity: str) -> tuple[np.ndarray, np.ndarray,
                                                                                  np.ndarray]:
    ticks = _column(batches, "tick").to_numpy().astype(np.int64)
    ns = _column(batches, "sim_time").cast(pa.int64()).to_numpy().astype(np.int64)
    scalars = _column(batches, "Scalars:scalars")
    lengths = scalars.value_lengths().to_numpy(zero_copy_only=False)
    if lengths.size and (lengths != width).any():
        raise ValueError(f"{entity}: rows of {sorted(set(lengths.tolist()))} values, expected {width}")
    values = scalars.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)
    order = np.argsort(ticks, kind="stable")
    ticks, ns, values = ticks[order], ns[order], values[order]
    if ticks.size > 1 and (np.diff(ticks) <= 0).any():
        raise ValueError(f"{entity}: duplicate ticks in the recording")
    return ticks, ns, values


def read_recording(path: Path | str) -> dict[str, np.ndarray]:
    """Every run's arrays from a recording (a run folder or an .rrd file).

    Keys (with "RUN/" in front for a run prefix, e.g. "smc/e"): ``tick`` (int64),
    ``sim_time_ns`` (int64), ``sim_time`` (s, float64), one float64 array per channel, shape (N,);
    and ``series/NAME/x``, ``series/NAME/COLUMN`` for arrays logged with ``log_series``.
    """
    static, temporal = _scan(recording_path(path))
    out: dict[str, np.ndarray] = {}
    for doc in _layouts(static):
        p = doc["prefix"]
        columns: dict[str, np.ndarray] = {}
        ref: tuple[np.ndarray, np.ndarray] | None = None
        for entity, members in doc["entities"].items():
            batches = temporal.get(f"{p}/{entity}", [])
            if batches:
                ticks, ns, values = _read_entity(batches, len(members), f"{p}/{entity}")
            else:
                ticks, ns, values = (np.zeros(0, np.int64), np.zeros(0, np.int64),
                                     np.zeros((0, len(members))))
            if ref is None:
                ref = (ticks, ns)
            elif not np.array_equal(ref[0], ticks):
                raise ValueError(f"{p}/{entity}: ticks differ from the run's other entities")
            for j, c in enumerate(members):
                columns[c] = values[:, j]
        assert ref is not None  # a layout has at least one entity
        out[_key(p, "tick")] = ref[0]
        out[_key(p, "sim_time_ns")] = ref[1]
        out[_key(p, "sim_time")] = ref[1] * 1e-9
        for c in doc["channels"]:
            out[_key(p, c)] = columns[c]
        for name, info in doc["series"].items():
            for j, col in enumerate(info["names"]):
                rb = static[f"{p}/series/{name}/{col}"]
                if j == 0:
                    out[_key(p, f"series/{name}/x")] = np.asarray(
                        rb.column("BarChart:abscissa").to_pylist()[-1][0]["buffer"], dtype=np.float64)
                out[_key(p, f"series/{name}/{col}")] = np.asarray(
                    rb.column("BarChart:values").to_pylist()[-1][0]["buffer"], dtype=np.float64)
    return out


def read_events(path: Path | str) -> list[Event]:
    """Every run's event log, ordered by run and tick."""
    static, temporal = _scan(recording_path(path))
    events = []
    for doc in _layouts(static):
        p = doc["prefix"]
        for rb in temporal.get(f"{p}/events", []):
            ns = rb.column("sim_time").cast(pa.int64()).to_pylist()
            for t, s, lv, tx in zip(rb.column("tick").to_pylist(), ns, rb.column("TextLog:level").to_pylist(),
                                    rb.column("TextLog:text").to_pylist(), strict=True):
                events.append(Event(p.strip("/"), int(t), s * 1e-9, lv[0], tx[0]))
    return sorted(events, key=lambda e: (e.run, e.tick))


def read_metadata(path: Path | str) -> dict[str, Any]:
    """The static metadata (experiment, paper figure, seed, versions, parameters)."""
    static, _ = _scan(recording_path(path))
    if "/meta/metadata" not in static:
        raise ValueError("not a dsa-mj recording (no /meta/metadata entity)")
    return json.loads(_text(static["/meta/metadata"]))


def read_blueprint_views(path: Path | str) -> list[str]:
    """Names of the views of the blueprint embedded in a recording (empty if there is none)."""
    reader = rr.chunk.RrdReader(recording_path(path))
    names = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in rb.schema.names:
                names += [v[0] for v in rb.column("ViewBlueprint:display_name").to_pylist() if v]
    return names


def export(run: Path | str, fmt: str = "npz", output: Path | str | None = None) -> list[Path]:
    """Write a recording's arrays as npz (one file) or csv (one file per run and per series).

    npz holds every key of :func:`read_recording`, the events (``events/tick``, ``events/level``,
    ``events/text``, per run) and ``metadata`` (JSON). csv: a row of column names, ``# key: value``
    lines (experiment, seed, units), then one row per tick, floats with 17 significant digits
    (exact round trip); ``np.genfromtxt(f, delimiter=",", names=True)`` and
    ``pandas.read_csv(f, comment="#")`` both read it.
    Default output: next to the recording (recording.npz / recording.csv). Returns the paths.
    """
    if fmt not in ("npz", "csv"):
        raise ValueError(f"format {fmt!r} must be 'npz' or 'csv'")
    src = recording_path(run)
    data = read_recording(src)
    meta = read_metadata(src)
    events = read_events(src)
    out = Path(output) if output is not None else src.with_suffix(f".{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "npz":
        arrays = dict(data)
        for run_name in sorted({e.run for e in events}):
            ev = [e for e in events if e.run == run_name]
            arrays[_key(run_name, "events/tick")] = np.array([e.tick for e in ev], dtype=np.int64)
            arrays[_key(run_name, "events/level")] = np.array([e.level for e in ev])
            arrays[_key(run_name, "events/text")] = np.array([e.text for e in ev])
        arrays["metadata"] = np.array(json.dumps(meta))
        np.savez(out, **arrays)
        written = [out if out.suffix == ".npz" else out.with_suffix(out.suffix + ".npz")]
    else:
        written = _export_csv(data, meta, events, out)
    for w in written:
        print(f"wrote {w}", file=sys.stderr)
    return written


def _export_csv(data: dict[str, np.ndarray], meta: dict[str, Any], events: list[Event],
                out: Path) -> list[Path]:
    header = [f"# experiment: {meta['experiment']}", f"# paper_figure: {meta['paper_figure']}",
              f"# seed: {meta['seed']}", f"# fs_hz: {meta['fs_hz']}"]
    stem = out.with_suffix("")
    groups: dict[str, list[str]] = {}
    for key in data:
        head, _, name = key.rpartition("/")
        if "series/" in key:
            continue
        groups.setdefault(head, []).append(name)
    written = []
    for run_name, names in groups.items():
        target = out if not run_name else Path(f"{stem}.{run_name}.csv")
        channels = [n for n in names if n not in ("tick", "sim_time_ns", "sim_time")]
        cols = ["tick", "sim_time_ns", "sim_time", *channels]
        units = {"tick": "1", "sim_time_ns": "ns", "sim_time": "s"}
        units.update({c: CHANNEL_INFO[c].unit if c in CHANNEL_INFO else "" for c in channels})
        table = np.column_stack([data[_key(run_name, c)].astype(np.float64) for c in cols])
        fmt = ["%d", "%d"] + ["%.17g"] * (len(cols) - 2)
        with open(target, "w") as f:
            f.write(",".join(cols) + "\n")
            f.write("\n".join([*header, f"# run: {run_name or '/'}",
                               "# units: " + "; ".join(f"{c} [{units[c]}]" for c in cols)]) + "\n")
            np.savetxt(f, table, fmt=fmt, delimiter=",")
        written.append(target)
    series = sorted({key.rsplit("/", 1)[0] for key in data if "series/" in key})
    for s in series:
        cols = [k for k in data if k.startswith(s + "/")]
        names = [k.rsplit("/", 1)[1] for k in cols]
        target = Path(f"{stem}.{s.replace('/', '.')}.csv")
        with open(target, "w") as f:
            f.write(",".join(names) + "\n" + "\n".join(header) + "\n")
            np.savetxt(f, np.column_stack([data[k] for k in cols]), fmt="%.17g", delimiter=",")
        written.append(target)
    if events:
        target = Path(f"{stem}.events.csv")
        with open(target, "w") as f:
            f.write("run,tick,sim_time,level,text\n" + "\n".join(header) + "\n")
            for e in events:
                f.write(f"{e.run},{e.tick},{e.sim_time_s!r},{e.level},{json.dumps(e.text)}\n")
        written.append(target)
    return written


def viewer_executable() -> Path:
    """The rerun viewer shipped in the rerun-sdk wheel (or $RERUN_CLI_PATH)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
    else:
        spec = importlib.util.find_spec("rerun_cli")
        if spec is None or not spec.submodule_search_locations:
            raise FileNotFoundError("the rerun viewer is missing: pip install 'rerun-sdk>=0.41,<0.42'")
        exe = "rerun.exe" if os.name == "nt" else "rerun"
        path = Path(next(iter(spec.submodule_search_locations))) / exe
    if not path.is_file():
        raise FileNotFoundError(f"the rerun viewer is missing at {path}: reinstall rerun-sdk")
    return path


def view(run: Path | str, *, web: bool = False, executable: Path | str | None = None) -> int:
    """Open RUN/recording.rrd (or the given .rrd) in the rerun viewer; return its exit code.

    web: serve the web viewer instead (``rerun --serve-web``; for machines without a display).
    """
    path = recording_path(run)
    exe = Path(executable) if executable is not None else viewer_executable()
    if not web and not _has_display():
        print(f"no display (DISPLAY / WAYLAND_DISPLAY unset): on this machine use "
              f"`{exe} --serve-web {path}` and open the printed URL", file=sys.stderr)
        return 2
    args = [str(exe), *(["--serve-web"] if web else []), str(path)]
    try:
        return subprocess.call(args)
    except KeyboardInterrupt:
        return 130
