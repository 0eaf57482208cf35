"""Where a result came from: the library versions it was computed with, and a JSON-safe copy of it.

Every file the project writes (``result.json``, ``report.json``, a recording's metadata, the
design's JSON) goes through :func:`to_jsonable`, and records :func:`versions`.

This module imports no project module and nothing heavy (numpy only when it meets an array,
importlib.metadata and platform only when the versions are first asked for).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from pathlib import PurePath
from typing import Any

#: the libraries a result depends on: key in ``versions()`` (the import name) -> distribution name
LIBRARIES: dict[str, str] = {
    "mujoco": "mujoco",
    "numpy": "numpy",
    "scipy": "scipy",
    "control": "control",
    "filterpy": "filterpy",
    "rerun": "rerun-sdk",
}


def versions() -> dict[str, str]:
    """{"python": ..., then one entry per :data:`LIBRARIES` key}: the installed versions, or
    "missing" for a library that is not installed. Read from the installed distributions' metadata
    (nothing is imported); cached, so a second call costs nothing."""
    return dict(_installed_versions())


@functools.cache  # importlib.metadata scans the installed distributions: ~30 ms a call
def _installed_versions() -> tuple[tuple[str, str], ...]:
    import importlib.metadata  # ~60 ms to import (platform ~15 ms): only when a result is written
    import platform

    out = {"python": platform.python_version()}
    for key, dist in LIBRARIES.items():
        try:
            out[key] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:  # a missing optional library is recorded
            out[key] = "missing"
    return tuple(out.items())


def to_jsonable(x: Any) -> Any:
    """A copy of ``x`` that ``json.dumps`` writes as strict JSON.

    dicts (keys made strings), lists and tuples (-> lists), numpy arrays (-> nested lists), numpy
    scalars, dataclass instances (-> dicts of their fields), paths (-> strings) and enums (-> their
    value) are converted recursively; a float that is not finite (nan, inf) becomes None, since JSON
    has no such number. Anything else raises TypeError naming its type.
    """
    if x is None or isinstance(x, (str, bool)):
        return x
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, PurePath):
        return str(x)
    if isinstance(x, enum.Enum):
        return to_jsonable(x.value)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return to_jsonable(dataclasses.asdict(x))
    if type(x).__module__ == "numpy":
        import numpy as np

        if isinstance(x, np.ndarray):
            return to_jsonable(x.tolist())
        if isinstance(x, np.generic):  # np.bool_, np.integer, np.floating: to the Python scalar first
            return to_jsonable(x.item())
    raise TypeError(f"cannot write a {type(x).__module__}.{type(x).__qualname__} as JSON: {x!r}")
