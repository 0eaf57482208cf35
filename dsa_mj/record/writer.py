"""The buffered writer of one run: ticks in, ``send_columns`` blocks out.

The loop calls ``rec.append(tick, row)`` once per controller tick. ``append`` only keeps a
reference to the row tuple (about 0.25 us, see benchmarks/bench_record.py); every
``flush_every`` ticks the block is converted to an (N, k) array and sent with ``send_columns``,
one entity per group of channels (:class:`dsa_mj.record.channels.Layout`), so the memory held is
bounded by one block however long the run. Time is the integer tick: the ``tick`` sequence column
and ``sim_time`` = tick / fs as integer nanoseconds (:class:`TickClock`; never an accumulated or
rounded float). Values go in SI and are sent in their display units (x the channel's scale,
:mod:`dsa_mj.record.channels`: r - x_f in nm, positions in mm ...), which the layout document
records so that the reader converts back.

:class:`RunRecorder` writes one run (entity prefix) into a stream it is given;
:class:`dsa_mj.record.recorder.Recorder` owns the stream, its runs, metadata and blueprint.
"""

from __future__ import annotations

import errno
import itertools
import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr
from rerun.error_utils import catch_and_log_exceptions

from dsa_mj.record.channels import (
    CONTROLLER_ENTITY,
    DB_DISPLAY,
    DB_MAP,
    LAYOUT_FORMAT,
    LEVELS,
    RESERVED_NAMES,
    SCALE_MAP,
    STEP_ENTITIES,
    Layout,
    channel_label,
    channel_units,
    check_name,
    derived_info,
    display_units,
    run_label,
    to_db,
)
from dsa_mj.units import db_unit


def _scales_or_none(scales: np.ndarray) -> np.ndarray | None:
    """The scales, or None when all are 1 (nothing to multiply)."""
    return None if bool(np.all(scales == 1.0)) else scales


#: how long closing a recording may wait for rerun to write what it holds, s: a flush that takes
#: longer (a full disk, a sink that stopped answering) fails in one line instead of hanging
FLUSH_TIMEOUT_S = 8.0


class RecordingError(OSError):
    """The recording cannot be written (a full disk, a file too large, a sink that failed); the
    message is one line. ``errno``: the OS error rerun reported ("os error 28": ENOSPC), else EIO."""

    def __init__(self, message: str, cause: BaseException | str = ""):
        found = re.search(r"os error (\d+)", str(cause))
        code = int(found.group(1)) if found else errno.EIO
        super().__init__(code, message)

    def __str__(self) -> str:
        return self.strerror


def strict_rerun():
    """Rerun's own strict context: a wrong rerun call raises instead of dropping data with a warning."""
    return catch_and_log_exceptions(context="dsa_mj.record", strict=True)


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


def time_columns(ticks: np.ndarray, ns: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines of a block: ``tick`` (sequence) and ``sim_time`` (duration, ns)."""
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
        # (path, columns, display scales or None for all 1) of each entity, and of each derived one
        self._columns = [(f"{prefix}/{e}", layout.columns(e), _scales_or_none(layout.scales(e)))
                         for e in layout.entities]
        ch = layout.channels
        self._derived = [(f"{prefix}/{e}", ch.index(a), ch.index(b), derived_info(e).scale)
                         for e, (a, b) in layout.derived.items()]
        self._series: dict[str, dict[str, Any]] = {}
        self._controller: dict[str, str] = {}  # the controller's own signals: {name: SI unit}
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
    def stream(self) -> rr.RecordingStream | None:
        """The rerun recording stream this run writes to (None for a recorder in mode "off")."""
        return self._stream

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
        self._send_all(self._blocks(values), time_columns(ticks, self.clock.ns(ticks)))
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
        self._send_all(self._blocks(values), time_columns(ticks, self.clock.ns(ticks)))
        self.last_tick = int(ticks[-1])
        self.ticks_recorded += len(values)

    def _blocks(self, values: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """(entity path, block in display units) of every entity, from SI ``values`` (N, k)."""
        sends = [(path, values[:, cols] if scales is None else values[:, cols] * scales)
                 for path, cols, scales in self._columns]
        sends += [(path, (values[:, a] - values[:, b]) * scale) for path, a, b, scale in self._derived]
        return sends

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
        with strict_rerun():
            self._stream.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=block))

    # -- static description ------------------------------------------------------------------
    def _log_static(self) -> None:
        """Series names and the layout document, once (a declared but unused run writes nothing)."""
        if self._static_done:
            return
        self._static_done = True
        with strict_rerun():
            run = run_label(self.prefix)
            for entity, members in self.layout.entities.items():
                names = [f"{run}: {channel_label(c)}" if run else channel_label(c) for c in members]
                style = {"interpolation_mode": "StepAfter"} if entity in STEP_ENTITIES else {}
                self._stream.log(f"{self.prefix}/{entity}", rr.SeriesLines(names=names, **style), static=True)
            for entity in self.layout.derived:
                label = derived_info(entity).title
                self._stream.log(f"{self.prefix}/{entity}",
                                 rr.SeriesLines(names=[f"{run}: {label}" if run else label]), static=True)
        self._log_layout()
        # Out of the batcher now, ahead of the run's data: left there, static chunks reach the file
        # last, and a recording cut short (a killed run) would hold blocks nothing says how to read.
        self._stream.flush(timeout_sec=0.0)

    def _log_layout(self) -> None:
        own = self._controller  # recorded as they are (SI, scale 1), one entity each
        doc = {
            "format": LAYOUT_FORMAT,
            "prefix": self.prefix,
            "fs_hz": self.clock.fs,
            "channels": [*self.channels, *own],
            "units": {**channel_units(self.channels), **own},  # SI
            "display": {**display_units(self.channels),  # recorded value = SI x scale
                        **{c: {"unit": u, "scale": 1.0} for c, u in own.items()}},
            "entities": {**{e: list(m) for e, m in self.layout.entities.items()},
                         **{f"{CONTROLLER_ENTITY}/{c}": [c] for c in own}},
            "controller": dict(own),
            "derived": {e: list(ab) for e, ab in self.layout.derived.items()},
            "derived_display": {e: {"unit": derived_info(e).display_unit, "scale": derived_info(e).scale}
                                for e in self.layout.derived},
            "series": self._series,
        }
        with strict_rerun():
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
        with strict_rerun():
            self._stream.send_columns(f"{self.prefix}/events",
                                      indexes=time_columns(ticks, self.clock.ns(ticks)),
                                      columns=rr.TextLog.columns(text=[str(text)], level=[level]))

    def log_series(self, name: str, x: Any, y: Any, names: Sequence[str] | None = None, *,
                   x_label: str = "x", x_unit: str = "", y_unit: str = "",
                   x_display: tuple[float, str] | None = None,
                   y_display: tuple[float, str] | str | None = None) -> None:
        """Log non-time arrays (a PSD, a histogram, an FRF) as bar charts under series/NAME.

        x: shape (N,), the abscissa (e.g. Hz, N); y: shape (N,) or (N, m), one column per name; both
        SI, in ``x_unit`` and ``y_unit``: one quantity per series (a magnitude and a phase are two
        series, so that each panel shows one unit). x_display, y_display: (scale, unit) they are
        shown in, e.g. ``dsa_mj.units.psd_scale("error")`` = (1e18, "nm^2/Hz"); default: as given.
        ``y_display=DB_DISPLAY`` ("dB"): magnitudes (>= 0) shown as 20 log10(|y| / 1 y_unit), in
        "dB re 1 y_unit" (:func:`dsa_mj.units.db_unit`; "dB" for a ratio), as Bode plots are.
        Read back by :func:`read_recording` as ``series/NAME/x`` and ``series/NAME/<name>`` (SI).
        """
        check_name("series", name)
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
            check_name(f"series '{name}' column", n)
        x_scale, x_shown = x_display if x_display is not None else (1.0, x_unit)
        if isinstance(y_display, str):
            if y_display != DB_DISPLAY:
                raise ValueError(f"series '{name}': y_display must be (scale, unit) or {DB_DISPLAY!r}, "
                                 f"got {y_display!r}")
            if (y < 0).any():
                raise ValueError(f"series '{name}': shown in dB, y must be magnitudes >= 0, got "
                                 f"{float(np.nanmin(y))!r}")
            y_map, y_scale, y_shown = DB_MAP, 1.0, db_unit(y_unit)
        else:
            y_map = SCALE_MAP
            y_scale, y_shown = y_display if y_display is not None else (1.0, y_unit)
        if self._stream is None:
            return
        self._log_static()
        shown = to_db(y) if y_map == DB_MAP else y * y_scale
        x = x * x_scale
        steps = np.diff(x)
        widths = np.append(steps, steps[-1]) if steps.size and steps.min() > 0 else None
        with strict_rerun():
            for j, col in enumerate(names):
                self._stream.log(f"{self.prefix}/series/{name}/{col}",
                                 rr.BarChart(shown[:, j], abscissa=x, widths=widths), static=True)
        self._series[name] = {"names": list(names), "x_label": x_label, "x_unit": x_unit, "y_unit": y_unit,
                              "x_scale": float(x_scale), "y_scale": float(y_scale), "y_map": y_map,
                              "x_display_unit": x_shown, "y_display_unit": y_shown}
        self._log_layout()

    def log_controller_signals(self, tick0: int, signals: Mapping[str, Any],
                               units: Mapping[str, str]) -> None:
        """The signals a controller declared of its own (``LoopResult.controller_signals``, SI, one
        value per tick from ``tick0``; ``units``: {name: SI unit}), once its run has ended: each
        becomes the time channel ``{prefix}/controller/NAME``, titled "NAME [unit]", in the layout
        document with its unit (so :func:`dsa_mj.record.read_recording` and ``dsa-mj export`` give
        it back, in SI, beside the loop's channels). The values are recorded as they are (scale 1:
        the unit a controller declares is the one shown)."""
        if self._stream is None or not signals:
            return
        names = list(signals)
        for name in names:
            check_name("controller signal", name)
            if name in self.channels or name in RESERVED_NAMES or name in self._controller:
                raise ValueError(f"controller signal {name!r} is already a channel of run "
                                 f"'{self.prefix or '/'}'")
        values = [np.asarray(signals[n], dtype=np.float64).reshape(-1, 1) for n in names]
        if len({v.shape[0] for v in values}) != 1:
            raise ValueError(f"controller signals of different lengths: {[v.shape[0] for v in values]}")
        if not values[0].shape[0]:
            return
        self.flush()
        ticks = np.arange(tick0, tick0 + values[0].shape[0], dtype=np.int64)
        indexes = time_columns(ticks, self.clock.ns(ticks))
        run = run_label(self.prefix)
        self._log_static()
        paths = [f"{self.prefix}/{CONTROLLER_ENTITY}/{n}" for n in names]
        with strict_rerun():
            for name, path in zip(names, paths, strict=True):
                label = f"{name} [{units.get(name) or '1'}]"
                name_shown = f"{run}: {label}" if run else label
                self._stream.log(path, rr.SeriesLines(names=[name_shown]), static=True)
        self._send_all(list(zip(paths, values, strict=True)), indexes)
        self._controller.update({n: str(units.get(n, "")) for n in names})
        self._log_layout()

    @property
    def controller_signals(self) -> dict[str, str]:
        """The controller's own signals recorded so far: {name: SI unit}."""
        return dict(self._controller)

    @property
    def series(self) -> dict[str, dict[str, Any]]:
        """The series logged so far: {name: how it is recorded} (the layout document's "series")."""
        return {name: dict(info) for name, info in self._series.items()}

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
