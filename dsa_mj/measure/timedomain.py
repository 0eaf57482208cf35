"""Time-domain metrics of a run, in SI units (Table 2, Sec. 5): settling and positioning time, peak-to-peak
and peak values, and :func:`within` for holding a quantised measurement to a band (:data:`BAND_REL_TOL`).

Signals are 1-D arrays of samples (e.g. the measured error r - x_f in m, per tick); times in s.
"""

from __future__ import annotations

import math

import numpy as np

from dsa_mj.measure.checks import as_number, as_signal, same_length

#: Relative tolerance of a comparison with a band (|e| <= band, pp <= bound). The measured error
#: r - x_f is a whole number of interferometer counts (1.25 nm), so it can lie exactly on a band
#: (8 counts = 10 nm; a pp of 4 counts = 5 nm), but as a difference of two positions near 0.1 m it
#: carries their rounding, ~1e-17 m (up to ~2e-16 m at 1 m): 0.1 - 79999992 x 1.25e-9 reads
#: 1.00000000086e-8 m, outside a plain ``<= 10e-9``. 1e-6 of the band (1e-14 m on 10 nm) is far
#: above that rounding and far below one count (1e-5 of it), so the count decides. (1e-9 of the
#: band would not do: that 8-count error is 0.86e-9 of it at 0.1 m, 1.6e-8 at 1 m.)
BAND_REL_TOL = 1e-6


def within(value, bound: float):
    """value <= bound, up to :data:`BAND_REL_TOL` of bound: a quantised value lying on the bound
    is within it. Works elementwise on arrays; nan is never within."""
    return value <= bound * (1.0 + BAND_REL_TOL)


def settling_time(t, e, band: float, t_arrival: float) -> float:
    """Time after ``t_arrival`` from which |e| <= band (:func:`within`) for the rest of the record,
    s (Table 2).

    t: sample times, s, strictly increasing, shape (N,).  e: error samples (e.g. r - x_f), m, (N,).
    band: half-width of the error band, m (e.g. 10e-9 for +-10 nm).  t_arrival: the time the
    reference reaches its target (``Trajectory.t_end_s``), s, within the record.

    Returns 0.0 if |e| is already inside the band at every sample from t_arrival on; nan if the
    last sample is outside (the record ends before the error settles). Otherwise the time of
    the first sample of the final in-band stretch: resolution one sample, never optimistic.
    A nan in e (e.g. lost interferometer lock) counts as outside the band.
    """
    t = as_signal("t", t)
    e = as_signal("e", e, allow_nan=True)
    same_length(t=t, e=e)
    band = as_number("band", band, positive=True)
    t_arrival = as_number("t_arrival", t_arrival)
    if t.size > 1 and not (np.diff(t) > 0).all():
        raise ValueError("t must be strictly increasing")
    if not t[0] <= t_arrival <= t[-1]:
        raise ValueError(f"t_arrival = {t_arrival!r} s is outside the record [{t[0]!r}, {t[-1]!r}] s")
    after = t >= t_arrival
    outside = ~within(np.abs(e), band) & after  # nan compares False: outside
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == t.size - 1:
        return math.nan
    return float(t[last + 1] - t_arrival)


def positioning_time(t, e, band: float, t_start: float, t_arrival: float) -> float:
    """Travel time (t_arrival - t_start) plus ``settling_time`` in the band, s (Table 2).

    t_start, t_arrival: the trajectory's start and arrival times (``t0_s``, ``t_end_s``), s.
    nan if the error never settles within the record.
    """
    t_start = as_number("t_start", t_start)
    t_arrival = as_number("t_arrival", t_arrival)
    if t_arrival < t_start:
        raise ValueError(f"t_arrival = {t_arrival!r} s is before t_start = {t_start!r} s")
    return (t_arrival - t_start) + settling_time(t, e, band, t_arrival)


def peak_to_peak(x) -> float:
    """max(x) - min(x), in the units of x (e.g. m for the static error of Fig. 14(g)(h))."""
    x = as_signal("x", x)
    return float(x.max() - x.min())


def max_abs(x) -> float:
    """max |x|, in the units of x."""
    x = as_signal("x", x)
    return float(np.abs(x).max())
