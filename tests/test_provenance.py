"""The one JSON helper and the one versions helper every written result goes through."""

from __future__ import annotations

import enum
import importlib
import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dsa_mj.runtime.provenance import LIBRARIES, to_jsonable, versions


class Stop(enum.Enum):
    DONE = "completed"


@dataclass(frozen=True)
class Pair:
    a: float
    b: tuple[int, ...]


def test_to_jsonable_converts_what_results_hold_to_strict_json():
    x = {1: np.arange(3), "f": np.float64(0.5), "nan": math.nan, "inf": np.float32(np.inf), "i": np.int64(7),
         "b": np.bool_(True), "t": (1, 2.5, None), "p": Path("runs") / "x", "e": Stop.DONE,
         "d": Pair(math.nan, (1, 2)), "s": "text", "n": None, "flag": False}
    out = to_jsonable(x)
    assert out == {"1": [0, 1, 2], "f": 0.5, "nan": None, "inf": None, "i": 7, "b": True, "t": [1, 2.5, None],
                   "p": str(Path("runs") / "x"), "e": "completed", "d": {"a": None, "b": [1, 2]}, "s": "text",
                   "n": None, "flag": False}
    assert type(out["i"]) is int and type(out["b"]) is bool and type(out["f"]) is float
    json.loads(json.dumps(out, allow_nan=False))  # strict JSON: no NaN or Infinity tokens


def test_to_jsonable_refuses_what_it_cannot_write():
    with pytest.raises(TypeError, match="complex"):
        to_jsonable({"z": 1 + 2j})


def test_versions_names_each_library_by_its_import_name_with_its_installed_version():
    v = versions()
    assert list(v) == ["python", *LIBRARIES]
    assert v["python"] == platform.python_version()
    for module in LIBRARIES:
        try:
            expected = importlib.import_module(module).__version__  # an independent reading
        except ImportError:
            expected = "missing"
        assert v[module] == expected, module
    assert versions() is not versions() and versions() == v  # a fresh dict each call, cached values
