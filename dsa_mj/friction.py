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
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats
from scipy.ndimage import gaussian_filter1d

from dsa_mj.params import FrictionParams, beta_shape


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


class FrictionMap:
    """Breakaway force F_s(x_c) along the rail, N. Outside the rail the end values hold."""

    def __init__(self, p: FrictionParams, rng: np.random.Generator):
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
