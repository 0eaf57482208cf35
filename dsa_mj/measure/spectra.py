"""Spectra of a record, in SI units: the one-sided Welch PSD (units^2/Hz), the power in a band and the
fraction of the power below a frequency (Fig. 5, Fig. 16).

Signals are 1-D arrays of samples taken every 1/fs s; ``fs`` is in Hz.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from dsa_mj.measure.checks import as_number, as_segment, as_signal, same_length


def default_nperseg(n: int) -> int:
    """Welch segment length used when none is given: a quarter of the record (7 averages at
    50 % overlap), at least 256 samples, never more than the record."""
    return int(min(n, max(256, n // 4)))


def psd(x, fs: float, nperseg: int | None = None, window: str = "hann", noverlap: int | None = None,
        detrend: str | bool = "constant") -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density by Welch's method (scipy.signal.welch).

    x: samples, units U, shape (N,).  fs: sample rate, Hz.  nperseg: segment length (default
    ``default_nperseg(N)``; resolution fs/nperseg Hz). Returns (f in Hz, Pxx in U^2/Hz), each
    (nperseg//2 + 1,); sum(Pxx) * (f[1] - f[0]) is the mean square of the detrended x.
    """
    x = as_signal("x", x, min_len=2)
    fs = as_number("fs", fs, positive=True)
    nperseg = default_nperseg(x.size) if nperseg is None else as_segment(nperseg, x.size)
    f, pxx = signal.welch(x, fs=fs, window=window, nperseg=nperseg, noverlap=noverlap,
                          detrend=detrend, return_onesided=True, scaling="density")
    return f, pxx


def band_power(f, Pxx, f_lo: float, f_hi: float) -> float:
    """Power in [f_lo, f_hi] Hz of a one-sided PSD, U^2: the sum of Pxx * df over the bins whose
    centre lies in the band (bin sums keep Parseval exact; a sine's leakage stays counted as long
    as the band covers the window's main lobe).

    f: uniformly spaced frequencies, Hz, (M,).  Pxx: PSD, U^2/Hz, (M,).  f_hi may be inf.
    """
    f = as_signal("f", f, min_len=2)
    Pxx = as_signal("Pxx", Pxx, min_len=2)
    same_length(f=f, Pxx=Pxx)
    f_lo = as_number("f_lo", f_lo)
    f_hi = as_number("f_hi", f_hi, allow_inf=True)
    if f_hi < f_lo:
        raise ValueError(f"f_hi = {f_hi!r} Hz is below f_lo = {f_lo!r} Hz")
    df = np.diff(f)
    if not np.allclose(df, df[0], rtol=1e-9, atol=0.0) or df[0] <= 0:
        raise ValueError("f must be uniformly spaced and increasing (a Welch/periodogram grid)")
    inside = (f >= f_lo) & (f <= f_hi)
    return float(Pxx[inside].sum() * df[0])


def power_fraction_below(x, fs: float, f_cut: float, **psd_kwargs) -> float:
    """Fraction (0..1) of the detrended signal's power at or below f_cut Hz (Fig. 5: 80 Hz).

    x: samples, (N,).  fs: Hz.  psd_kwargs go to ``psd`` (nperseg, window, ...).
    """
    f_cut = as_number("f_cut", f_cut, positive=True)
    f, pxx = psd(x, fs, **psd_kwargs)
    total = band_power(f, pxx, 0.0, math.inf)
    if total <= 0.0:
        raise ValueError("x has no power after detrending (constant signal)")
    return band_power(f, pxx, 0.0, f_cut) / total
