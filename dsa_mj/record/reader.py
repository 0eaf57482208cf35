"""Reading recordings back: every run's arrays, its events, the metadata, the blueprint's views;
``dsa-mj export`` (:func:`export`: the arrays as npz or csv).

Works from the file alone: the ``meta/layout`` document each run writes (format
:data:`dsa_mj.record.channels.LAYOUT_FORMAT`) says which entity holds which channels and in which
display unit (the recording holds r - x_f in nm, positions in mm ...: SI x scale), so a
recording made with other channels or groups reads back the same way, and every array comes back
in SI units (recorded value / scale). Format 1 recordings (SI values, no scales) read as well.
Independent of the writer (it shares only the file-format constants of
:mod:`dsa_mj.record.channels`).

Damaged files (:mod:`dsa_mj.record.salvage`): the readers refuse one that lost data
(:class:`DamagedRecording`, one line); ``salvage=True`` reads what decodes instead, a channel's
ticks that did not survive being NaN. :func:`export` salvages and says in one line what is
missing; a recording without its footer (a killed run) exports with a one-line warning.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from dsa_mj.record.channels import (
    DB_MAP,
    READABLE_FORMATS,
    RECORDING_NAME,
    SCALE_MAP,
    channel_units,
    from_db,
    run_key,
)
from dsa_mj.record.salvage import FileCheck, read_chunks
from dsa_mj.runtime.files import atomic_write, atomic_write_text


class DamagedRecording(ValueError):
    """A recording file that lost data (cut off, garbled, undecodable messages); one line."""


class ExportError(ValueError):
    """An export that cannot be written (a read-only folder, a full disk); one line naming the file."""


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


@dataclass
class Scan:
    """A recording file read once: static chunks (the last one per entity wins) and temporal
    chunks by entity path, and how the file fared (:class:`~dsa_mj.record.salvage.FileCheck`)."""

    static: dict[str, pa.RecordBatch]
    temporal: dict[str, list[pa.RecordBatch]]
    check: FileCheck
    salvage: bool = False  #: read for salvage: entities that lack some of a run's ticks are NaN there
    #: run -> (entity, ticks it lacks) for the entities that lack some of the run's ticks
    #: (salvaged; filled in by read-back)
    holed: dict[str, list[tuple[str, int]]] = field(default_factory=dict)


def scan(path: Path | str, salvage: bool = False) -> Scan:
    """Read a recording (a run folder or an .rrd file). A file that lost data raises
    :class:`DamagedRecording` unless ``salvage`` (then what decodes is read)."""
    chunks, check = read_chunks(recording_path(path))
    if check.damaged and not salvage:
        raise DamagedRecording(f"damaged recording {check.summary()}; `dsa-mj export` keeps what decodes")
    static: dict[str, pa.RecordBatch] = {}
    temporal: dict[str, list[pa.RecordBatch]] = {}
    for chunk in chunks:
        rb = chunk.to_record_batch()
        if chunk.is_static:
            static[chunk.entity_path] = rb
        else:
            temporal.setdefault(chunk.entity_path, []).append(rb)
    return Scan(static, temporal, check, salvage)


def _text(rb: pa.RecordBatch) -> str:
    return rb.column("TextDocument:text").to_pylist()[-1][0]


def _layouts(static: dict[str, pa.RecordBatch]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for entity, rb in static.items():
        if entity.endswith("/meta/layout"):
            doc = json.loads(_text(rb))
            if doc.get("format") not in READABLE_FORMATS:
                raise ValueError(f"{entity}: layout format {doc.get('format')} is not one of "
                                 f"{', '.join(map(str, READABLE_FORMATS))} (a newer dsa-mj wrote it?)")
            out.append(doc)
    if not out and "/meta/metadata" not in static:
        raise DamagedRecording("not a dsa-mj recording, or its metadata did not survive (no /meta/metadata "
                               "or meta/layout entity)")
    return sorted(out, key=lambda d: d["prefix"])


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


def read_recording(path: Path | str, salvage: bool = False) -> dict[str, np.ndarray]:
    """Every run's arrays from a recording (a run folder or an .rrd file).

    Keys (with "RUN/" in front for a run prefix, e.g. "smc/e"): ``tick`` (int64),
    ``sim_time_ns`` (int64), ``sim_time`` (s, float64), one float64 array per channel, shape (N,);
    and ``series/NAME/x``, ``series/NAME/COLUMN`` for arrays logged with ``log_series``. Every
    value in SI units (the channel's unit in :data:`dsa_mj.record.CHANNEL_INFO`): the recorded
    display value divided by the scale the layout document gives.
    salvage: read a damaged file's surviving chunks (see :func:`scan`).
    """
    return _arrays(scan(path, salvage))


def _arrays(sc: Scan) -> dict[str, np.ndarray]:
    static, temporal = sc.static, sc.temporal
    out: dict[str, np.ndarray] = {}
    for doc in _layouts(static):
        p = doc["prefix"]
        display = doc.get("display", {})  # format 1: SI values, no scales
        read = {}
        for entity, members in doc["entities"].items():
            batches = temporal.get(f"{p}/{entity}", [])
            if batches:
                read[entity] = _read_entity(batches, len(members), f"{p}/{entity}")
            else:
                read[entity] = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, len(members))))
        assert read  # a layout has at least one entity
        ticks, ns = next(iter(read.values()))[:2]
        if any(not np.array_equal(ticks, t) for t, _, _ in read.values()):
            if sc.check.whole:
                raise ValueError(f"{p}: ticks differ between the run's entities")
            if not sc.salvage:  # e.g. a killed run: its last block reached some entities only
                raise DamagedRecording(f"{sc.check.summary()}; the entities of run {p} end at different "
                                       "ticks: `dsa-mj export` keeps what each has")
            ticks, ns = _union(read.values())  # salvaged: a channel's lost ticks are NaN
            sc.holed[p.strip("/")] = [(e, ticks.size - t.size) for e, (t, _, _) in read.items()
                                      if t.size < ticks.size]
        columns: dict[str, np.ndarray] = {}
        for entity, members in doc["entities"].items():
            t, _, values = read[entity]
            at = np.searchsorted(ticks, t)
            for j, c in enumerate(members):
                scale = display.get(c, {}).get("scale", 1.0)
                col = np.full(ticks.size, np.nan)
                col[at] = values[:, j] if scale == 1.0 else values[:, j] / scale
                columns[c] = col
        out[run_key(p, "tick")] = ticks
        out[run_key(p, "sim_time_ns")] = ns
        out[run_key(p, "sim_time")] = ns * 1e-9
        for c in doc["channels"]:
            out[run_key(p, c)] = columns[c]
        for name, info in doc["series"].items():
            x_scale, y_scale = info.get("x_scale", 1.0), info.get("y_scale", 1.0)
            y_map = info.get("y_map", SCALE_MAP)  # formats 1, 2: scaled (or SI) values
            if y_map not in (SCALE_MAP, DB_MAP):
                raise ValueError(f"{p}/series/{name}: y_map {y_map!r} is not {SCALE_MAP!r} or {DB_MAP!r} "
                                 "(a newer dsa-mj wrote it?)")
            for j, col in enumerate(info["names"]):
                rb = static.get(f"{p}/series/{name}/{col}")
                if rb is None:  # lost with a damaged message
                    continue
                if j == 0:
                    x = rb.column("BarChart:abscissa").to_pylist()[-1][0]["buffer"]
                    out[run_key(p, f"series/{name}/x")] = np.asarray(x, dtype=np.float64) / x_scale
                y = np.asarray(rb.column("BarChart:values").to_pylist()[-1][0]["buffer"], dtype=np.float64)
                out[run_key(p, f"series/{name}/{col}")] = from_db(y) if y_map == DB_MAP else y / y_scale
    return out


@dataclass(frozen=True)
class SeriesUnits:
    """The units of one array of a series: ``unit`` SI (what :func:`read_recording` gives),
    ``shown`` what the viewer shows ("dB re 1 m/V" for a magnitude in m/V shown in dB)."""

    unit: str
    shown: str


def read_series_units(path: Path | str, salvage: bool = False) -> dict[str, SeriesUnits]:
    """The units of every series array, by :func:`read_recording`'s key ("RUN/series/NAME/x",
    "series/NAME/COLUMN")."""
    return _series_units(scan(path, salvage).static)


def _series_units(static: dict[str, pa.RecordBatch]) -> dict[str, SeriesUnits]:
    units: dict[str, SeriesUnits] = {}
    for doc in _layouts(static):
        p = doc["prefix"]
        for name, info in doc["series"].items():
            x_unit, y_unit = info.get("x_unit", ""), info.get("y_unit", "")
            units[run_key(p, f"series/{name}/x")] = SeriesUnits(x_unit, info.get("x_display_unit", x_unit))
            for col in info["names"]:
                units[run_key(p, f"series/{name}/{col}")] = SeriesUnits(y_unit,
                                                                        info.get("y_display_unit", y_unit))
    return units


def _channel_units(static: dict[str, pa.RecordBatch]) -> dict[str, str]:
    """{read_recording key: SI unit} of every time channel, as each run's layout document states it
    (the loop's channels and a controller's own signals alike; a format-1 document lacking one:
    the unit :data:`dsa_mj.record.CHANNEL_INFO` gives)."""
    units: dict[str, str] = {}
    for doc in _layouts(static):
        stated = doc.get("units", {})
        for c in doc["channels"]:
            units[run_key(doc["prefix"], c)] = stated.get(c, channel_units([c])[c])
    return units


def _union(entities) -> tuple[np.ndarray, np.ndarray]:
    """The sorted union of the entities' ticks, with their sim_time (ns)."""
    ticks = np.concatenate([t for t, _, _ in entities])
    ns = np.concatenate([n for _, n, _ in entities])
    ticks, first = np.unique(ticks, return_index=True)
    return ticks, ns[first]


def read_events(path: Path | str, salvage: bool = False) -> list[Event]:
    """Every run's event log, ordered by run and tick."""
    return _events(scan(path, salvage))


def _events(sc: Scan) -> list[Event]:
    static, temporal = sc.static, sc.temporal
    events = []
    for doc in _layouts(static):
        p = doc["prefix"]
        for rb in temporal.get(f"{p}/events", []):
            ns = rb.column("sim_time").cast(pa.int64()).to_pylist()
            for t, s, lv, tx in zip(rb.column("tick").to_pylist(), ns, rb.column("TextLog:level").to_pylist(),
                                    rb.column("TextLog:text").to_pylist(), strict=True):
                events.append(Event(p.strip("/"), int(t), s * 1e-9, lv[0], tx[0]))
    return sorted(events, key=lambda e: (e.run, e.tick))


def read_metadata(path: Path | str, salvage: bool = False) -> dict[str, Any]:
    """The static metadata (experiment, paper figure, seed, versions, parameters)."""
    return _metadata(scan(path, salvage))


def _metadata(sc: Scan) -> dict[str, Any]:
    if "/meta/metadata" not in sc.static:
        raise DamagedRecording("not a dsa-mj recording, or its metadata did not survive (no /meta/metadata "
                               "entity)")
    return json.loads(_text(sc.static["/meta/metadata"]))


#: the blueprint components :func:`read_blueprint` reads, and the :class:`BlueprintView` field of each
VIEW_FIELDS = (("ViewBlueprint:display_name", "name"), ("ViewBlueprint:class_identifier", "kind"),
               ("ViewBlueprint:space_origin", "origin"), ("ViewContents:query", "contents"))


@dataclass(frozen=True)
class BlueprintView:
    """One view of a recording's blueprint: its title, its class ("TimeSeries", "BarChart" ...), its
    origin and what it shows (entity path queries, "$origin" replaced by the origin)."""

    name: str
    kind: str
    origin: str
    contents: tuple[str, ...]


def read_blueprint(path: Path | str) -> list[BlueprintView]:
    """The views of the blueprint a viewer shows for a recording: the last one sent (a recording
    whose series no view of its layout shows gets a second blueprint as it closes,
    :meth:`dsa_mj.record.Recorder.close`); empty if there is none."""
    reader = rr.chunk.RrdReader(recording_path(path))
    last: tuple[int, list[BlueprintView]] | None = None
    for store in reader.blueprints():
        fields: dict[str, dict[str, Any]] = {}
        sent = 0
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            if "log_time" in rb.schema.names and rb.num_rows:
                sent = max(sent, int(rb.column("log_time").cast(pa.int64()).to_numpy().max()))
            entity = chunk.entity_path
            view = entity.removesuffix("/ViewContents")
            for column, key in VIEW_FIELDS:
                if column in rb.schema.names:
                    values = [v for v in rb.column(column).to_pylist() if v]
                    if values:
                        fields.setdefault(view, {})[key] = values[-1]
        views = []
        for f in fields.values():
            if "name" not in f:
                continue
            origin = f.get("origin", ["/"])[0]
            contents = tuple(q.replace("$origin", origin.rstrip("/") or "") for q in f.get("contents", []))
            views.append(BlueprintView(f["name"][0], f.get("kind", [""])[0], origin, contents))
        if last is None or sent >= last[0]:
            last = (sent, views)
    return last[1] if last is not None else []


def read_blueprint_views(path: Path | str) -> list[str]:
    """Names of the views of the blueprint a viewer shows for a recording (:func:`read_blueprint`)."""
    return [v.name for v in read_blueprint(path)]


def export(run: Path | str, fmt: str = "npz", output: Path | str | None = None) -> list[Path]:
    """Write a recording's arrays as npz (one file) or csv (one file per run and per series).

    npz holds every key of :func:`read_recording`, the events (``events/tick``, ``events/level``,
    ``events/text``, per run) and ``metadata`` (JSON). csv: a row of column names, ``# key: value``
    lines (experiment, seed, units), then one row per tick, floats with 17 significant digits
    (exact round trip of what :func:`read_recording` gives); ``np.genfromtxt(f, delimiter=",",
    names=True)`` and ``pandas.read_csv(f, comment="#")`` both read it. Both hold SI units (m, V,
    s), not the viewer's nm / um / mm: the csv header and the npz key ``units`` say so.
    Default output: next to the recording (recording.npz / recording.csv). Returns the paths.
    A file that cannot be written raises :class:`ExportError` (one line naming it).
    A damaged recording is salvaged (the chunks that decode; a channel's lost ticks are NaN) and
    one line on stderr says what is missing (:func:`loss_report`); so does a recording without its
    footer (a killed run), whose content is otherwise whole.
    """
    if fmt not in ("npz", "csv"):
        raise ValueError(f"format {fmt!r} must be 'npz' or 'csv'")
    src = recording_path(run)
    sc = scan(src, salvage=True)
    try:
        data, events = _arrays(sc), _events(sc)
        meta, series_units = _metadata(sc), _series_units(sc.static)
        units = _channel_units(sc.static)
    except DamagedRecording:
        if not sc.check.damaged:
            raise
        raise DamagedRecording(f"damaged recording {sc.check.summary()}; nothing of the run survived") \
            from None
    if not sc.check.whole:  # damaged, or without its footer: one line of what survived
        print(f"export: warning: {loss_report(sc, data)}", file=sys.stderr)
    out = Path(output) if output is not None else src.with_suffix(f".{fmt}")
    try:
        written = _write_export(fmt, out, data, meta, events, series_units, units)
    except OSError as e:  # each file is written atomically: a failed one leaves no part behind
        where = e.filename or out
        raise ExportError(f"cannot write the export {where}: {e.strerror or e}") from None
    for w in written:
        print(f"wrote {w}", file=sys.stderr)
    return written


def _write_export(fmt: str, out: Path, data: dict[str, np.ndarray], meta: dict[str, Any], events: list,
                  series_units: dict[str, SeriesUnits], units: dict[str, str]) -> list[Path]:
    """Write the export's file(s) at ``out`` (see :func:`export`); the paths written. units: each
    time channel's SI unit by key (:func:`_channel_units`)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "npz":
        arrays = dict(data)
        for run_name in sorted({e.run for e in events}):
            ev = [e for e in events if e.run == run_name]
            arrays[run_key(run_name, "events/tick")] = np.array([e.tick for e in ev], dtype=np.int64)
            arrays[run_key(run_name, "events/level")] = np.array([e.level for e in ev])
            arrays[run_key(run_name, "events/text")] = np.array([e.text for e in ev])
        arrays["metadata"] = np.array(json.dumps(meta))
        arrays["units"] = np.array(json.dumps(_units_note(data, series_units, units)))
        target = out if out.suffix == ".npz" else out.with_suffix(out.suffix + ".npz")  # as np.savez names it
        written = [atomic_write(target, lambda f: np.savez(f, **arrays))]
    else:
        written = _export_csv(data, meta, events, out, series_units, units)
    return written


TIME_UNITS = {"tick": "1", "sim_time_ns": "ns", "sim_time": "s"}
SI_NOTE = ("values in SI units (m, V, s; the viewer shows nm, um, mm, magnitudes in dB): dsa-mj export "
           "converts back")


def _units_note(data: dict[str, np.ndarray], series_units: dict[str, SeriesUnits],
                channel_si: dict[str, str]) -> dict[str, str]:
    """{key: SI unit} of the exported arrays, with the note that every array is SI."""
    units = {"note": SI_NOTE}
    for key in data:
        if "series/" in key:
            if key in series_units:
                units[key] = series_units[key].unit
            continue
        name = key.rpartition("/")[2]
        units[key] = TIME_UNITS.get(name) or channel_si.get(key, channel_units([name])[name])
    return units


def loss_report(sc: Scan, data: dict[str, np.ndarray]) -> str:
    """One line: the file's problems, and per run the ticks kept, the ticks missing between them
    and the entities that lost some of the run's ticks (their channels NaN there)."""
    runs = []
    for key in sorted(k for k in data if k == "tick" or k.endswith("/tick")):
        prefix = key[:-len("tick")]
        ticks = data[key]
        label = prefix.rstrip("/") or "run"
        if not ticks.size:
            runs.append(f"{label}: no ticks")
            continue
        breaks = np.flatnonzero(np.diff(ticks) > 1)
        starts, ends = np.r_[ticks[0], ticks[breaks + 1]], np.r_[ticks[breaks], ticks[-1]]
        text = f"{label}: ticks " + ", ".join(f"{a}-{b}" for a, b in zip(starts.tolist(), ends.tolist(),
                                                                           strict=True)) + " kept"
        if breaks.size:
            text += f" ({int((starts[1:] - ends[:-1] - 1).sum())} missing between)"
        for entity, lost in sc.holed.get(prefix.strip("/"), []):
            text += f", {entity} lost at {lost} of them (NaN)"
        runs.append(text)
    tail = " and anything after it" if sc.check.cut_at is not None else ""
    return "; ".join(sc.check.problems()) + tail + " -- " + ("; ".join(runs) if runs else "no run survived")


def _export_csv(data: dict[str, np.ndarray], meta: dict[str, Any], events: list[Event],
                out: Path, series_units: dict[str, SeriesUnits], channel_si: dict[str, str]) -> list[Path]:
    header = [f"# experiment: {meta['experiment']}", f"# paper_figure: {meta['paper_figure']}",
              f"# seed: {meta['seed']}", f"# fs_hz: {meta['fs_hz']}", f"# {SI_NOTE}"]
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
        units = dict(TIME_UNITS)
        units.update({c: channel_si.get(run_key(run_name, c), channel_units([c])[c]) for c in channels})
        table = np.column_stack([data[run_key(run_name, c)].astype(np.float64) for c in cols])
        fmt = ["%d", "%d"] + ["%.17g"] * (len(cols) - 2)
        head = ",".join(cols) + "\n" + "\n".join([*header, f"# run: {run_name or '/'}",
                                                  "# units: " + "; ".join(f"{c} [{units[c]}]" for c in cols)])
        written.append(_write_csv(target, head, table, fmt))
    series = sorted({key.rsplit("/", 1)[0] for key in data if "series/" in key})
    for s in series:
        cols = [k for k in data if k.startswith(s + "/")]
        names = [k.rsplit("/", 1)[1] for k in cols]
        target = Path(f"{stem}.{s.replace('/', '.')}.csv")
        lines = list(header)
        if all(k in series_units for k in cols):
            pairs = list(zip(names, cols, strict=True))
            lines.append("# units: " + "; ".join(f"{n} [{series_units[k].unit or '1'}]" for n, k in pairs))
            lines.append("# shown in the viewer: " + "; ".join(f"{n} [{series_units[k].shown or '1'}]"
                                                                for n, k in pairs))
        written.append(_write_csv(target, ",".join(names) + "\n" + "\n".join(lines),
                                  np.column_stack([data[k] for k in cols]), "%.17g"))
    if events:
        target = Path(f"{stem}.events.csv")
        atomic_write_text(target, "run,tick,sim_time,level,text\n" + "\n".join(header) + "\n" + "".join(
            f"{e.run},{e.tick},{e.sim_time_s!r},{e.level},{json.dumps(e.text)}\n" for e in events))
        written.append(target)
    return written


def _write_csv(target: Path, head: str, table: np.ndarray, fmt: str | list[str]) -> Path:
    """``head`` (its lines), then ``table``'s rows as comma-separated ``fmt``, written atomically."""
    def write(f) -> None:
        f.write(head + "\n")
        np.savetxt(f, table, fmt=fmt, delimiter=",")
    return atomic_write(target, write, text=True)
