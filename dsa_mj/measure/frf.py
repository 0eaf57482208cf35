"""Frequency responses from records: the estimator of a periodic excitation, its noise floor, and
the H1 estimator of a random one.

* :func:`periodic_frf`: the response y/u at the lines of a periodic excitation (the multisine of
  dsa_mj/measure/excitation.py), from the DFT of each whole period after the transient, with no
  leakage: H = mean_p Y_p / mean_p U_p. Open loop (u the excitation) this is the network analyser's
  answer. In closed loop, with e the periodic signal injected and u the plant input, it is the
  indirect (joint input-output) estimate H = S_ey / S_eu: with E_p the same in every period, S_ey /
  S_eu = mean(E* Y_p) / mean(E* U_p) = mean Y_p / mean U_p. Unlike the plain H1 = S_uy / S_uu it is
  not biased by the noise the feedback carries into u (H1 tends to -1/C where the loop gain is
  large); e itself is not needed. Its standard error comes from the spread of the per-period
  ratios Y_p / U_p; the coherence is the periodic share of the power of u and of y at each line.
* :func:`noise_floor`: the |H| a line would show with no excitation (y's power between the lines).
* :func:`welch_frf`: H1 = S_uy / S_uu by Welch averages, for a random (non-periodic) excitation,
  with the coherence and the random error of Bendat & Piersol.

Each returns a :class:`Frf`: a plain frozen dataclass rather than python-control's
FrequencyResponseData, which has no standard error, works in rad/s and would tie the measurement to
the control library; ``ct.frd(frf.H, 2 * np.pi * frf.f_hz)`` makes one when a design needs it.
Signals are 1-D arrays per tick; units Hz and those of the signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from dsa_mj.measure.checks import as_count, as_number, as_segment, as_signal, same_length
from dsa_mj.measure.excitation import Lines


@dataclass(frozen=True, eq=False)
class Frf:
    """A measured frequency response: f_hz (Hz), H (complex, units(y)/units(u)), H_std (its standard
    error: the rms error of the complex estimate), coherence (0..1; None when not estimated),
    averages (the periods or segments H_std was estimated from: its degrees of freedom, for a test
    of a fit's residual against it; None when not estimated)."""

    f_hz: np.ndarray
    H: np.ndarray
    H_std: np.ndarray
    coherence: np.ndarray | None = None
    averages: int | None = None


def _periods(x: np.ndarray, lines: Lines, skip: int, periods: int, detrend: bool) -> np.ndarray:
    """The DFT of each whole period after ``skip`` (rows), every bin; ``detrend``: less the straight
    line through each period's first sample and the next period's."""
    n = lines.n
    seg = x[skip * n:(skip + periods) * n].reshape(periods, n)
    if detrend:
        ends = x[skip * n + n:(skip + periods) * n + 1:n]
        seg = seg - seg[:, :1] - (ends - seg[:, 0])[:, None] * (np.arange(n) / n)[None, :]
    return np.fft.rfft(seg, axis=1)


def _whole_periods(u: np.ndarray, y: np.ndarray, lines: Lines, skip: int, extra: int) -> int:
    same_length(u=u, y=y)
    periods = (u.size - extra) // lines.n - skip
    if periods < 1:
        raise ValueError(f"{u.size} samples hold {(u.size - extra) // lines.n} periods of {lines.n}; "
                         f"need more than skip = {skip}")
    return periods


def periodic_frf(u, y, lines: Lines, skip: int = 1, detrend: bool = False) -> Frf:
    """y/u at ``lines`` over the whole periods after the first ``skip`` (the transient).

    u: the input (or any signal the periodic excitation drives: u = S e gives S from (e, u)), y: the
    output, both per tick, the same length; a trailing part period is dropped. detrend: remove from
    u and y, per period, the straight line through its first sample and the first of the next period
    (needs one sample beyond the last period). The periodic response is untouched (it takes the same
    value there); a slow wander that is not periodic (a carriage's tracking error drifting with the
    friction along the rail) would otherwise leak into every line with an amplitude falling only as
    1/f. Returns an :class:`Frf` at ``lines.f_hz``; with a single period H_std is nan.
    """
    u = as_signal("u", u, min_len=2)
    y = as_signal("y", y, min_len=2)
    skip = as_count("skip", skip, 0)
    periods = _whole_periods(u, y, lines, skip, 1 if detrend else 0)
    U = _periods(u, lines, skip, periods, detrend)[:, lines.k]
    Y = _periods(y, lines, skip, periods, detrend)[:, lines.k]
    U_mean, Y_mean = U.mean(axis=0), Y.mean(axis=0)
    if (np.abs(U_mean) == 0).any():
        raise ValueError("u carries no power at some of the lines")
    H = Y_mean / U_mean
    with np.errstate(divide="ignore", invalid="ignore"):
        coherence = np.minimum(np.abs(U_mean) ** 2 / np.mean(np.abs(U) ** 2, axis=0),
                               np.abs(Y_mean) ** 2 / np.mean(np.abs(Y) ** 2, axis=0))
    if periods == 1:
        return Frf(lines.f_hz, H, np.full(lines.count, np.nan), coherence, None)
    # standard error of the complex mean: the rms of the per-period deviations / sqrt(periods)
    std = np.sqrt((np.abs(Y / U - H) ** 2).sum(axis=0) / (periods - 1) / periods)
    return Frf(lines.f_hz, H, std, coherence, periods)


def noise_floor(u, y, lines: Lines, skip: int = 1) -> np.ndarray:
    """The |y/u| a line would show with no excitation: y's mean power per period on the unexcited
    bins (DC left out), interpolated linearly to each line, over u's mean power at the line, as an
    amplitude ratio. Lines whose |H| is not well above it (10x) are unreliable. Same records and
    periods as :func:`periodic_frf`."""
    u = as_signal("u", u, min_len=2)
    y = as_signal("y", y, min_len=2)
    skip = as_count("skip", skip, 0)
    periods = _whole_periods(u, y, lines, skip, 0)
    P_uu = np.mean(np.abs(_periods(u, lines, skip, periods, False)[:, lines.k]) ** 2, axis=0)
    P_yy = np.mean(np.abs(_periods(y, lines, skip, periods, False)) ** 2, axis=0)
    free = np.ones(P_yy.size, bool)
    free[lines.k] = False
    free[0] = False
    bins = np.arange(P_yy.size)
    return np.sqrt(np.interp(lines.k, bins[free], P_yy[free]) / P_uu)


def welch_frf(u, y, fs: float, nperseg: int) -> Frf:
    """H1 = S_uy / S_uu of a random excitation u (e.g. white noise) by Welch averages (Hann,
    50 % overlap, the mean of each segment removed; scipy.signal.csd / welch).

    u, y: (N,) per tick; fs: Hz; nperseg: segment length (resolution fs/nperseg Hz). H1 is unbiased
    by output noise, not by noise in u (in closed loop use a periodic excitation and
    :func:`periodic_frf`). Returns an :class:`Frf` on every bin 0..fs/2 with the coherence and the
    random error |H| sqrt((1 - coh) / (coh n_d)) of n_d segments (Bendat & Piersol, Random Data,
    9.90-9.91: magnitude and phase together).
    """
    u = as_signal("u", u, min_len=2)
    y = as_signal("y", y, min_len=2)
    same_length(u=u, y=y)
    fs = as_number("fs", fs, positive=True)
    kw = {"nperseg": as_segment(nperseg, u.size), "window": "hann", "noverlap": None, "detrend": "constant"}
    f, s_uy = signal.csd(u, y, fs=fs, **kw)  # scipy: conj(U) Y
    _, s_uu = signal.welch(u, fs=fs, **kw)
    _, s_yy = signal.welch(y, fs=fs, **kw)
    segments = (u.size - kw["nperseg"]) // (kw["nperseg"] - kw["nperseg"] // 2) + 1
    with np.errstate(divide="ignore", invalid="ignore"):
        H = s_uy / s_uu
        coherence = np.abs(s_uy) ** 2 / (s_uu * s_yy)
        std = np.abs(H) * np.sqrt((1 - coherence) / (coherence * segments))
    return Frf(f, H, std, coherence, segments)

