"""Nested dicts and their dotted keys: ``{"fine": {"k_N_per_m": 48.0}}`` <-> ``{"fine.k_N_per_m": 48.0}``.

The dotted key of a value is the keys on the way to it joined with ".": the TOML path of a rig
parameter (``fine.k_N_per_m``, ``--config`` files, sweep specs, calibrated.toml), the column of a
sweep's results (``tr1.settling_s``, ``rest_window_s.0``: list items by index). :func:`flatten`
and :func:`unflatten` are the one pair of functions between the two forms.

No project imports.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

SEPARATOR = "."


def flatten(tree: Mapping[str, Any], *, lists: bool = False,
            descend: Callable[[str, Mapping[str, Any]], bool] | None = None) -> dict[str, Any]:
    """Every leaf of ``tree`` by its dotted key, in depth-first order ({"tr1": {"a": 1}} -> {"tr1.a": 1}).

    A leaf is a value that is not a dict: with ``lists``, lists and tuples are descended into too,
    their items keyed by index (``rest_window_s.0``); else they are leaves. ``descend(key, table)``,
    if given, decides for each dict (by its dotted key) whether it is descended into or is a leaf
    itself. An empty dict (or list) has no leaves. ValueError when two leaves get the same dotted
    key (``{"a.b": 1, "a": {"b": 2}}``)."""
    out: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        items = node.items() if isinstance(node, Mapping) else enumerate(node)
        for k, v in items:
            key = f"{prefix}{k}"
            if isinstance(v, Mapping) and (descend is None or descend(key, v)):
                walk(v, key + SEPARATOR)
            elif lists and isinstance(v, (list, tuple)):
                walk(v, key + SEPARATOR)
            elif key in out:
                raise ValueError(f"the dotted key '{key}' names two values")
            else:
                out[key] = v

    walk(tree, "")
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Nested dicts from dotted keys ({"fine.k_N_per_m": v} -> {"fine": {"k_N_per_m": v}}), in the
    keys' order; ValueError when a key is both a value and a table ({"a": 1, "a.b": 2})."""
    out: dict[str, Any] = {}
    for key, v in flat.items():
        *tables, name = key.split(SEPARATOR)
        d = out
        for i, t in enumerate(tables):
            d = d.setdefault(t, {})
            if not isinstance(d, dict):
                raise ValueError(f"'{SEPARATOR.join(tables[:i + 1])}' is a value and a table (by '{key}')")
        if name in d:
            raise ValueError(f"'{key}' is given twice, or is a value and a table")
        d[name] = v
    return out
