"""Position-dependent breakaway friction of the coarse roller bearings (Sec. 3.4, Fig. 6).

The paper gives only the statistics of 200 push tests: breakaway between 7.7 N and 40.2 N,
mean 19.0 N, std 6.1 N, depending on position. The map here is a seeded random field along the
rail that has exactly those statistics at its knots:

1. a Beta law on [min, max] with the paper's mean and std (method of moments);
2. ``knots`` values = its quantiles at plotting positions i/(knots-1) (so the extremes are the
   paper's 7.7 N and 40.2 N, and mean/std follow the law);
3. the seed decides their arrangement along the rail: the values are assigned by rank to a
   Gaussian random field with the given correlation length (neighbouring positions similar);
4. between knots the breakaway force is interpolated linearly.

The plant writes ``breakaway_N(x_c)`` into MuJoCo's dry friction of the bearing every tick.

A *measured* map (``[friction] map_file``, written by :func:`save_friction_map`, e.g. a calibrated
twin's, dsa_mj/twin/calibrate.py) replaces the random field: its values on its uniform grid are the
knots, and the seed no longer matters for friction.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.ndimage import gaussian_filter1d

from dsa_mj.params import ConfigError, FrictionParams, beta_shape
from dsa_mj.runtime.files import atomic_write


def beta_law(p: FrictionParams) -> stats.rv_continuous:
    """The Beta law on [min_N, max_N] with mean mean_N and standard deviation std_N (N).

    Its shape parameters come from :func:`dsa_mj.params.beta_shape` (method of moments), which
    refuses statistics no such law has with a ConfigError (also when the config is loaded)."""
    a, b = beta_shape(p)
    return stats.beta(a, b, loc=p.min_N, scale=p.max_N - p.min_N)


@functools.lru_cache(maxsize=8)
def _knot_values(p: FrictionParams) -> np.ndarray:
    """The law's quantiles at the plotting positions i/(knots-1), N (read-only)."""
    q = beta_law(p).ppf(np.linspace(0.0, 1.0, p.knots))
    q.setflags(write=False)
    return q


def save_friction_map(path: str | Path, x_m: np.ndarray, F_N: np.ndarray, description: str = "") -> Path:
    """Write a measured breakaway map: F_N (N) at the uniformly spaced positions x_m (m)."""
    x, F = np.asarray(x_m, dtype=float), np.asarray(F_N, dtype=float)
    _check_map(x, F, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: np.savez(fh, x_m=x, F_N=F, description=np.str_(description)))


def _check_map(x: np.ndarray, F: np.ndarray, where: str) -> None:
    if x.ndim != 1 or x.shape != F.shape or x.size < 2 or not (np.isfinite(x).all() and np.isfinite(F).all()):
        raise ConfigError(f"{where}: a friction map needs x_m and F_N, equal 1-D arrays of >= 2 finite "
                          "values")
    dx = np.diff(x)
    if not (dx[0] > 0 and np.allclose(dx, dx[0], rtol=1e-6, atol=0.0)) or (F < 0).any():
        raise ConfigError(f"{where}: a friction map needs uniformly increasing x_m and F_N >= 0")


class FrictionMap:
    """Breakaway force F_s(x_c) along the rail, N. Outside the rail the end values hold."""

    def __init__(self, p: FrictionParams, rng: np.random.Generator):
        if p.map_file:
            self.x_knots, values = _load_map(p.map_file)
            self.dx = float(self.x_knots[1] - self.x_knots[0])
            self._set(values)
            return
        if p.rail_max_m <= p.rail_min_m:
            raise ValueError("friction rail_max_m must exceed rail_min_m")
        n = p.knots
        self.x_knots = np.linspace(p.rail_min_m, p.rail_max_m, n)
        self.dx = float(self.x_knots[1] - self.x_knots[0])
        quantiles = _knot_values(p)
        field = rng.standard_normal(n)
        if p.correlation_m > 0:
            field = gaussian_filter1d(field, sigma=p.correlation_m / self.dx, mode="reflect")
        order = np.argsort(field, kind="stable")
        values = np.empty(n)
        values[order] = quantiles  # rank of the field decides which quantile sits where
        self._set(values)

    def _set(self, values: np.ndarray) -> None:
        n = values.size
        self.F_knots = values
        self._x0 = float(self.x_knots[0])
        self._values = values.tolist()  # Python floats: the scalar lookup below runs every tick
        self._last = n - 1

    def breakaway_N(self, x_c: float) -> float:
        """F_s at carriage position x_c (m), linear between knots; scalar and cheap."""
        s = (x_c - self._x0) / self.dx
        if s <= 0.0:
            return self._values[0]
        i = int(s)
        if i >= self._last:
            return self._values[self._last]
        w = s - i
        return self._values[i] * (1.0 - w) + self._values[i + 1] * w


def _load_map(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            x, F = np.asarray(z["x_m"], dtype=float), np.asarray(z["F_N"], dtype=float)
    except FileNotFoundError as e:
        raise ConfigError(f"friction.map_file not found: {path}") from e
    except (KeyError, ValueError, OSError) as e:
        raise ConfigError(f"friction.map_file {path}: not a friction map ({e})") from e
    _check_map(x, F, f"friction.map_file {path}")
    return x, F
