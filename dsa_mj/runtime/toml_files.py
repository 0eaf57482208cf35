"""TOML text and files from nested dicts, with comments: the project's one TOML writer (tomlkit; the
standard library reads TOML, ``tomllib``, but does not write it).

    write_toml(path, {"format": "dsa-mj move 1", "move": {"start_m": 0.0, "target_m": 0.1}},
               comments={"move.target_m": "m"}, header="a move file")

gives (written atomically, dsa_mj/runtime/files.py)

    # a move file

    format = "dsa-mj move 1"

    [move]
    start_m = 0.0
    target_m = 0.1  # m

Each dict is a table, its plain values before its sub-tables (a table of tables only has no header
of its own: ``[a.b]``, not ``[a]`` then ``[a.b]``); lists and tuples are arrays. Floats are written
exactly (shortest repr, ``nan`` and ``inf`` included) and strings escaped as TOML needs, so
``tomllib`` reads back the very values given. Comments are keyed by dotted key (``move.target_m``,
dsa_mj/runtime/dotted.py), on a value or on a table's header.

No project imports but dsa_mj.runtime.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.items import Item, Table

from dsa_mj.runtime.dotted import SEPARATOR
from dsa_mj.runtime.files import atomic_write_text

#: between a value and its comment
COMMENT_GAP = "  "


def toml_text(data: Mapping[str, Any], comments: Mapping[str, str] | None = None, header: str = "") -> str:
    """``data`` as TOML text (see the module docstring). ``comments``: {dotted key: one line} put
    after that value or table header as ``# line``; ``header``: comment lines at the top, then a
    blank line. TypeError for a value TOML cannot hold (None, an object); ValueError for a comment
    of a key not in ``data`` or one of more than one line."""
    pending = dict(comments or {})
    for key, text in pending.items():
        if "\n" in text or "\r" in text:
            raise ValueError(f"the comment on '{key}' is more than one line: {text!r}")
    doc = tomlkit.document()
    if header:
        for line in header.splitlines():
            doc.add(tomlkit.comment(line))
        doc.add(tomlkit.nl())
    _fill(doc, data, "", pending)
    if pending:
        raise ValueError(f"comments on keys that are not in the data: {', '.join(pending)}")
    return tomlkit.dumps(doc)


def write_toml(path: str | Path, data: Mapping[str, Any], comments: Mapping[str, str] | None = None,
               header: str = "") -> Path:
    """:func:`toml_text` written to ``path`` atomically; returns ``path``."""
    return atomic_write_text(path, toml_text(data, comments, header))


def _fill(container: Any, table: Mapping[str, Any], prefix: str, pending: dict[str, str]) -> None:
    """Add ``table``'s values, then its sub-tables, to the tomlkit ``container``."""
    values = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
    tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    for k, v in values.items():
        key = f"{prefix}{k}"
        container.add(k, _commented(tomlkit.item(_plain(v, key)), pending.pop(key, None)))
    for k, v in tables.items():
        key = f"{prefix}{k}"
        note = pending.pop(key, None)
        holds_values = any(not isinstance(x, Mapping) for x in v.values())
        sub = tomlkit.table(is_super_table=bool(v) and not holds_values and note is None)
        _fill(sub, v, key + SEPARATOR, pending)
        container.add(k, _commented(sub, note))


def _commented(item: Item | Table, note: str | None) -> Item | Table:
    if note is not None:
        item.comment(note)
        item.trivia.comment_ws = COMMENT_GAP
    return item


def _plain(v: Any, key: str) -> Any:
    """``v`` as the plain Python value tomlkit writes (numpy scalars to int / float, tuples to lists)."""
    if isinstance(v, (bool, str)):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x, f"{key}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, Mapping):
        return {k: _plain(x, f"{key}{SEPARATOR}{k}") for k, x in v.items()}
    raise TypeError(f"'{key}' = {v!r}: TOML holds numbers, strings, booleans, arrays and tables only")
