"""Reading recordings back: every run's arrays, its events, the metadata, the blueprint's views;
``dsa-mj export`` (:func:`export`: the arrays as npz or csv).

Works from the file alone: the ``meta/layout`` document each run writes (format
:data:`dsa_mj.record.channels.LAYOUT_FORMAT`) says which entity holds which channels, so a
recording made with other channels or groups reads back the same way. Independent of the writer
(it shares only the file-format constants of :mod:`dsa_mj.record.channels`).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from dsa_mj.record.channels import LAYOUT_FORMAT, RECORDING_NAME, channel_units, run_key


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
        out[run_key(p, "tick")] = ref[0]
        out[run_key(p, "sim_time_ns")] = ref[1]
        out[run_key(p, "sim_time")] = ref[1] * 1e-9
        for c in doc["channels"]:
            out[run_key(p, c)] = columns[c]
        for name, info in doc["series"].items():
            for j, col in enumerate(info["names"]):
                rb = static[f"{p}/series/{name}/{col}"]
                if j == 0:
                    out[run_key(p, f"series/{name}/x")] = np.asarray(
                        rb.column("BarChart:abscissa").to_pylist()[-1][0]["buffer"], dtype=np.float64)
                out[run_key(p, f"series/{name}/{col}")] = np.asarray(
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
            arrays[run_key(run_name, "events/tick")] = np.array([e.tick for e in ev], dtype=np.int64)
            arrays[run_key(run_name, "events/level")] = np.array([e.level for e in ev])
            arrays[run_key(run_name, "events/text")] = np.array([e.text for e in ev])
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
        units.update(channel_units(channels))
        table = np.column_stack([data[run_key(run_name, c)].astype(np.float64) for c in cols])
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
