"""A sweep's results on disk: one parquet part per finished task, consolidated into one table.

    DIR/parts/<task_id>.parquet   one row, written atomically (dsa_mj/runtime/files.py)
    DIR/results.parquet           every row; rewritten atomically by :func:`consolidate`

A task's row is in the store as soon as its part file exists, so a sweep that is killed (even with
SIGKILL) loses only the tasks in flight. :func:`read_table` unites the consolidated table and the
parts not yet consolidated (a part wins over an older row of the same task); columns that some rows
lack (a failed task has no figures) are null there.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from dsa_mj.runtime.dotted import flatten
from dsa_mj.runtime.files import atomic_write

PARTS = "parts"
TABLE = "results.parquet"
ID = "task_id"
#: the prefix of a row's column per report row of its checks (``row.static_precision``: all pass)
ROW_PREFIX = "row."


def sim_columns(sim: dict[str, Any]) -> dict[str, Any]:
    """A result's ``sim`` figures as a row's columns: every leaf by its dotted key, list items by
    their index ({"tr1": {"a": 1, "w": [2.0]}} -> {"tr1.a": 1, "tr1.w.0": 2.0}: dsa_mj.runtime.dotted);
    non-finite floats become None (null)."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in flatten(sim, lists=True).items()}


def row_columns(checks: list[dict[str, Any]]) -> dict[str, bool]:
    """``row.<id>`` per report row the checks (result.json's) feed: do all of its checks pass?"""
    out: dict[str, bool] = {}
    for c in checks:
        if c["row"] is not None:
            key = f"{ROW_PREFIX}{c['row']}"
            out[key] = out.get(key, True) and bool(c["pass"])
    return out


def table_of(rows: list[dict[str, Any]]) -> pa.Table:
    """Rows (dicts, possibly with different keys) as one table; columns in first-seen order."""
    columns: dict[str, None] = {}
    for r in rows:
        columns.update(dict.fromkeys(r))
    return pa.table({c: pa.array([r.get(c) for r in rows]) for c in columns})


def write_row(out: Path, row: dict[str, Any]) -> Path:
    """Store one task's row (it must have ``task_id``) as its part file; return the path."""
    parts = Path(out) / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    path = parts / f"{row[ID]}.parquet"
    return atomic_write(path, lambda f: pq.write_table(table_of([row]), f))


def _part_files(out: Path) -> list[Path]:
    parts = Path(out) / PARTS
    return sorted(parts.glob("*.parquet"), key=lambda p: p.stat().st_mtime_ns) if parts.is_dir() else []


def read_rows(out: Path) -> dict[str, dict[str, Any]]:
    """Every stored row by task id (the consolidated table, then the parts, newest last)."""
    rows: dict[str, dict[str, Any]] = {}
    table = Path(out) / TABLE
    sources = ([table] if table.exists() else []) + _part_files(out)
    for path in sources:
        try:
            found = pq.read_table(path).to_pylist()
        except (OSError, pa.ArrowInvalid):  # a part cut short by a crash of the file system: lost task
            continue
        for r in found:
            rows[r[ID]] = r
    return rows


def read_table(out: Path, task_ids: list[str] | None = None) -> pa.Table:
    """The results as one table: all stored rows, or those of ``task_ids`` in that order."""
    rows = read_rows(out)
    chosen = list(rows.values()) if task_ids is None else [rows[i] for i in task_ids if i in rows]
    return table_of(chosen)


def consolidate(out: Path) -> pa.Table:
    """Write DIR/results.parquet with every row, then remove the parts it now holds; return it."""
    parts = _part_files(out)
    table = read_table(out)
    if parts or not (Path(out) / TABLE).exists():
        atomic_write(Path(out) / TABLE, lambda f: pq.write_table(table, f))
        for p in parts:
            p.unlink(missing_ok=True)
    return table
