"""A learned feedforward: a per-tick table of commands added to the controller's, beside the reference.

At tick n every loop engine (Python, compiled, the rig's own compiled loop) applies

    u_f[n] = u_f,ctrl[n] + f_f[n],   u_c[n] = u_c,ctrl[n] + f_c[n]   (V)

where (u_f,ctrl, u_c,ctrl) is what the controller's ``step`` returned and f = (f_f, f_c) the table
(the "parallel" arrangement of iterative learning control: the learned signal enters at the plant's
input, beside the feedback; D. A. Bristow, M. Tharayil, A. G. Alleyne, "A survey of iterative
learning control", IEEE Control Systems Magazine 26(3), 2006, Fig. 1). The controller does not see
f: a table that cancels a repeatable disturbance force leaves the plant as the controller's model
(its Kalman filter included) describes it. The recorded u_f, u_c are the sums (what the rig got).

The table is indexed by the tick of the run, n = 0 at the record's start (the reference's t = 0):
beyond its end, f = 0. It is stored in an ``.npz`` (:meth:`Feedforward.save`) with its sampling rate
and what it was learned for (free text); ``dsa-mj run EXPERIMENT --feedforward FILE`` applies one.

No project imports beyond numpy and the atomic writer: the loop and the commands read this.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dsa_mj.runtime.files import atomic_write

#: the table's rows in the (2, ticks) array the engines read
ROW_F, ROW_C = 0, 1
#: the file's format (the keys of the .npz)
FORMAT = "dsa-mj feedforward 1"


class FeedforwardError(ValueError):
    """A feedforward file that cannot be applied (one line: the file and why)."""


@dataclass(frozen=True)
class Feedforward:
    """f_f[n], f_c[n] (V) for n = 0, 1, ... at ``fs_hz``; ``about``: what it was learned for (JSON)."""

    fs_hz: float
    u_f_V: np.ndarray
    u_c_V: np.ndarray
    about: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        u_f = np.ascontiguousarray(self.u_f_V, dtype=float)
        u_c = np.ascontiguousarray(self.u_c_V, dtype=float)
        if u_f.ndim != 1 or u_f.shape != u_c.shape:
            raise FeedforwardError(f"the feedforward's u_f and u_c must be 1-D of one length, got shapes "
                                   f"{u_f.shape} and {u_c.shape}")
        if not (np.isfinite(u_f).all() and np.isfinite(u_c).all()):
            raise FeedforwardError("the feedforward holds a non-finite command")
        if not (self.fs_hz > 0 and math.isfinite(self.fs_hz)):
            raise FeedforwardError(f"the feedforward's fs_hz must be positive, got {self.fs_hz!r}")
        object.__setattr__(self, "u_f_V", u_f)
        object.__setattr__(self, "u_c_V", u_c)

    @classmethod
    def zeros(cls, fs_hz: float, ticks: int, about: dict[str, Any] | None = None) -> Feedforward:
        """No feedforward over ``ticks`` ticks."""
        return cls(fs_hz, np.zeros(ticks), np.zeros(ticks), dict(about or {}))

    @property
    def ticks(self) -> int:
        return int(self.u_f_V.size)

    def table(self, fs_hz: float, n_ticks: int) -> np.ndarray:
        """The (2, n_ticks) array the engines add (rows ROW_F, ROW_C; 0 V past the table's end).
        FeedforwardError if it was made for another sampling rate."""
        if abs(fs_hz - self.fs_hz) > 1e-9 * fs_hz:
            raise FeedforwardError(f"the feedforward is sampled at {self.fs_hz:g} Hz, "
                                   f"the rig at {fs_hz:g} Hz")
        out = np.zeros((2, n_ticks))
        m = min(n_ticks, self.ticks)
        out[ROW_F, :m] = self.u_f_V[:m]
        out[ROW_C, :m] = self.u_c_V[:m]
        return out

    def save(self, path: str | Path) -> Path:
        """Write the table to ``path`` (.npz, atomically); returns the path."""
        return atomic_write(path, lambda f: np.savez(
            f, format=np.array(FORMAT), fs_hz=np.array(self.fs_hz), u_f_V=self.u_f_V, u_c_V=self.u_c_V,
            about=np.array(json.dumps(self.about, sort_keys=True))))


def load_feedforward(path: str | Path) -> Feedforward:
    """The table in ``path``; FeedforwardError (one line naming the file) for a missing, damaged or
    foreign file."""
    path = Path(path)
    if not path.is_file():
        raise FeedforwardError(f"{path}: no such feedforward file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files or str(z["format"]) != FORMAT:
                raise FeedforwardError(f"{path}: not a feedforward file of dsa-mj (no format {FORMAT!r}; "
                                       "dsa-mj learn writes them)")
            about = json.loads(str(z["about"])) if "about" in z.files else {}
            return Feedforward(float(z["fs_hz"]), z["u_f_V"], z["u_c_V"], about)
    except FeedforwardError as e:
        raise FeedforwardError(f"{path}: {e}" if not str(e).startswith(str(path)) else str(e)) from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise FeedforwardError(f"{path}: not a readable feedforward file ({type(e).__name__}: {e})") from None
