"""Metrics of a run and frequency-domain measurement tools, all in SI units.

Time-domain: settling and positioning time (Table 2), peak-to-peak and peak values, and
:func:`within` for holding a quantised measurement to a band (see :data:`BAND_REL_TOL`).
Spectra: one-sided Welch PSD (units^2/Hz), band power, fraction of power below a frequency (Fig. 5,
Fig. 16). Frequency responses: the H1 estimator from input/output records, the indirect estimator
for closed-loop records, and a leakage-free estimator for periodic excitation; a multisine (the
"network analyser" source) and a sine sweep. Fits: the fine actuator model (2) and the coarse mass
line (7) to a measured FRF (Sec. 3.1, Table 1).

Signals are 1-D arrays of samples taken every 1/fs s; ``fs`` is in Hz.
This module never imports mujoco.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _signal(name: str, x, min_len: int = 1, allow_nan: bool = False, complex_ok: bool = False) -> np.ndarray:
    """``x`` as a 1-D float (or complex) array, or a ValueError that names it."""
    arr = np.asarray(x, dtype=complex if complex_ok else float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.size < min_len:
        raise ValueError(f"{name} needs at least {min_len} samples, got {arr.size}")
    bad = ~np.isfinite(arr)
    if allow_nan:
        bad &= ~np.isnan(arr)
    if bad.any():
        what = "inf" if allow_nan else "nan or inf"
        raise ValueError(f"{name} contains {what} (first at index {np.argmax(bad)})")
    return arr


def _number(name: str, value, positive: bool = False, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v!r}")
    return v


def _same_length(**arrays: np.ndarray) -> None:
    sizes = {k: v.size for k, v in arrays.items()}
    if len(set(sizes.values())) != 1:
        listed = ", ".join(f"{k}={n}" for k, n in sizes.items())
        raise ValueError(f"arrays must have the same length: {listed}")


# --------------------------------------------------------------------------------------------
# time domain
# --------------------------------------------------------------------------------------------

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
    t = _signal("t", t)
    e = _signal("e", e, allow_nan=True)
    _same_length(t=t, e=e)
    band = _number("band", band, positive=True)
    t_arrival = _number("t_arrival", t_arrival)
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
    t_start = _number("t_start", t_start)
    t_arrival = _number("t_arrival", t_arrival)
    if t_arrival < t_start:
        raise ValueError(f"t_arrival = {t_arrival!r} s is before t_start = {t_start!r} s")
    return (t_arrival - t_start) + settling_time(t, e, band, t_arrival)


def peak_to_peak(x) -> float:
    """max(x) - min(x), in the units of x (e.g. m for the static error of Fig. 14(g)(h))."""
    x = _signal("x", x)
    return float(x.max() - x.min())


def max_abs(x) -> float:
    """max |x|, in the units of x."""
    x = _signal("x", x)
    return float(np.abs(x).max())


# --------------------------------------------------------------------------------------------
# spectra
# --------------------------------------------------------------------------------------------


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
    x = _signal("x", x, min_len=2)
    fs = _number("fs", fs, positive=True)
    nperseg = default_nperseg(x.size) if nperseg is None else _segment(nperseg, x.size)
    f, pxx = signal.welch(x, fs=fs, window=window, nperseg=nperseg, noverlap=noverlap,
                          detrend=detrend, return_onesided=True, scaling="density")
    return f, pxx


def _segment(nperseg, n: int) -> int:
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) or nperseg < 2:
        raise ValueError(f"nperseg must be an integer >= 2, got {nperseg!r}")
    if nperseg > n:
        raise ValueError(f"nperseg = {nperseg} exceeds the record length {n}")
    return int(nperseg)


def band_power(f, Pxx, f_lo: float, f_hi: float) -> float:
    """Power in [f_lo, f_hi] Hz of a one-sided PSD, U^2: the sum of Pxx * df over the bins whose
    centre lies in the band (bin sums keep Parseval exact; a sine's leakage stays counted as long
    as the band covers the window's main lobe).

    f: uniformly spaced frequencies, Hz, (M,).  Pxx: PSD, U^2/Hz, (M,).  f_hi may be inf.
    """
    f = _signal("f", f, min_len=2)
    Pxx = _signal("Pxx", Pxx, min_len=2)
    _same_length(f=f, Pxx=Pxx)
    f_lo = _number("f_lo", f_lo)
    f_hi = _number("f_hi", f_hi, allow_inf=True)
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
    f_cut = _number("f_cut", f_cut, positive=True)
    f, pxx = psd(x, fs, **psd_kwargs)
    total = band_power(f, pxx, 0.0, math.inf)
    if total <= 0.0:
        raise ValueError("x has no power after detrending (constant signal)")
    return band_power(f, pxx, 0.0, f_cut) / total


# --------------------------------------------------------------------------------------------
# frequency responses
# --------------------------------------------------------------------------------------------


def _welch_kwargs(n: int, nperseg, window, noverlap, detrend) -> dict:
    return {"nperseg": _segment(nperseg, n), "window": window, "noverlap": noverlap, "detrend": detrend}


def _coherence(pxy: np.ndarray, pxx: np.ndarray, pyy: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(pxy) ** 2 / (pxx * pyy)


def frf_estimate(u, y, fs: float, nperseg: int, window: str = "hann", noverlap: int | None = None,
                 detrend: str | bool = "constant") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open-loop frequency response y/u by the H1 estimator, H = S_uy / S_uu (Welch averages).

    u: input samples (e.g. u_f in V), y: output samples (e.g. x_f in m), both (N,); fs: Hz.
    Returns (f in Hz, H complex in units(y)/units(u), coherence in 0..1), each (nperseg//2 + 1,).
    H1 is unbiased by output noise; with feedback (noise reaching u) use ``frf_from_excitation``.
    For a periodic multisine with nperseg = its period, window="boxcar" gives no leakage.
    """
    u = _signal("u", u, min_len=2)
    y = _signal("y", y, min_len=2)
    _same_length(u=u, y=y)
    fs = _number("fs", fs, positive=True)
    kw = _welch_kwargs(u.size, nperseg, window, noverlap, detrend)
    f, s_uy = signal.csd(u, y, fs=fs, **kw)  # scipy: conj(U) Y
    _, s_uu = signal.welch(u, fs=fs, **kw)
    _, s_yy = signal.welch(y, fs=fs, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = s_uy / s_uu
    return f, H, _coherence(s_uy, s_uu, s_yy)


def frf_from_excitation(e, u, y, fs: float, nperseg: int, window: str = "hann", noverlap: int | None = None,
                        detrend: str | bool = "constant") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plant response y/u from closed-loop data, indirect method: H = S_ey / S_eu.

    e: the external excitation added in the loop (uncorrelated with the noise), u: plant input,
    y: plant output, all (N,); fs: Hz. Unbiased by noise that the feedback carries into u, where
    H1 would tend to -1/C. Returns (f in Hz, H, coherence) with coherence the lower of the
    e->u and e->y coherences (how much of each signal the excitation explains).
    """
    e = _signal("e", e, min_len=2)
    u = _signal("u", u, min_len=2)
    y = _signal("y", y, min_len=2)
    _same_length(e=e, u=u, y=y)
    fs = _number("fs", fs, positive=True)
    kw = _welch_kwargs(e.size, nperseg, window, noverlap, detrend)
    f, s_eu = signal.csd(e, u, fs=fs, **kw)
    _, s_ey = signal.csd(e, y, fs=fs, **kw)
    _, s_ee = signal.welch(e, fs=fs, **kw)
    _, s_uu = signal.welch(u, fs=fs, **kw)
    _, s_yy = signal.welch(y, fs=fs, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = s_ey / s_eu
    coh = np.minimum(_coherence(s_eu, s_ee, s_uu), _coherence(s_ey, s_ee, s_yy))
    return f, H, coh


def frf_periodic(u, y, fs: float, period: int, f_lines,
                 skip_periods: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Leakage-free response y/u at the lines of a periodic excitation (e.g. ``multisine``).

    u, y: (N,) samples holding whole periods of ``period`` samples (a trailing part is dropped);
    the first ``skip_periods`` are discarded as transient. f_lines: the excited lines, Hz, on the
    grid k fs/period. Returns (H at f_lines, its standard error from the spread between periods;
    nan with a single period), complex, units(y)/units(u).
    """
    u = _signal("u", u, min_len=2)
    y = _signal("y", y, min_len=2)
    _same_length(u=u, y=y)
    fs = _number("fs", fs, positive=True)
    if isinstance(period, bool) or not isinstance(period, (int, np.integer)) or period < 2:
        raise ValueError(f"period must be an integer >= 2, got {period!r}")
    if isinstance(skip_periods, bool) or not isinstance(skip_periods, (int, np.integer)) or skip_periods < 0:
        raise ValueError(f"skip_periods must be an integer >= 0, got {skip_periods!r}")
    n_periods = u.size // period - skip_periods
    if n_periods < 1:
        raise ValueError(f"{u.size} samples hold {u.size // period} periods of {period}; "
                         f"need more than skip_periods = {skip_periods}")
    k = _line_indices(f_lines, fs, period)
    sl = slice(skip_periods * period, (skip_periods + n_periods) * period)
    U = np.fft.rfft(u[sl].reshape(n_periods, period), axis=1)[:, k]
    Y = np.fft.rfft(y[sl].reshape(n_periods, period), axis=1)[:, k]
    if (np.abs(U.mean(axis=0)) == 0).any():
        raise ValueError("u carries no power at some of f_lines")
    H = Y.mean(axis=0) / U.mean(axis=0)
    if n_periods == 1:
        return H, np.full(k.size, np.nan)
    Hp = Y / U
    return H, Hp.std(axis=0, ddof=1) / math.sqrt(n_periods)


def _line_indices(f_lines, fs: float, period: int) -> np.ndarray:
    f_lines = _signal("f_lines", f_lines)
    k = f_lines * period / fs
    ki = np.rint(k).astype(int)
    if not np.allclose(k, ki, rtol=0.0, atol=1e-6) or (ki < 0).any() or (ki > period // 2).any():
        raise ValueError(f"f_lines must lie on the grid k fs/period = k * {fs / period!r} Hz up to fs/2")
    return ki


def multisine(fs: float, n: int, f_lo: float, f_hi: float, amplitude: float, *,
              lines_per_octave: float | None = None, phases: str = "schroeder",
              seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One period of an equal-amplitude multisine, the source of a network-analyser measurement.

    fs: Hz; n: period in samples (frequency grid fs/n Hz); [f_lo, f_hi]: band, Hz (DC and the
    Nyquist line are never excited); amplitude: peak |x| of the result, in the units of the
    excitation (e.g. V). lines_per_octave: None excites every grid line in the band, else about
    that many log-spaced lines per octave (rounded to the grid, duplicates dropped: dense grids
    are needed for many lines at low frequency). phases: "schroeder" (low crest factor,
    deterministic) or "random" (uniform, from ``seed``).

    Returns (x of shape (n,), f_lines in Hz of shape (K,)). Tile x for several periods
    (``np.tile``), discard the first as transient, and use ``frf_periodic`` (or ``frf_estimate``
    with nperseg = n and window="boxcar"): the lines then fall exactly on FFT bins.
    """
    fs = _number("fs", fs, positive=True)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4:
        raise ValueError(f"n must be an integer >= 4 samples, got {n!r}")
    f_lo = _number("f_lo", f_lo, positive=True)
    f_hi = _number("f_hi", f_hi, positive=True)
    amplitude = _number("amplitude", amplitude, positive=True)
    if f_hi < f_lo:
        raise ValueError(f"f_hi = {f_hi!r} Hz is below f_lo = {f_lo!r} Hz")
    df = fs / n
    k_lo = max(1, math.ceil(f_lo / df - 1e-9))
    k_hi = min((n - 1) // 2, math.floor(f_hi / df + 1e-9))  # strictly below Nyquist
    if k_hi < k_lo:
        raise ValueError(f"no FFT line in [{f_lo!r}, {f_hi!r}] Hz on the grid fs/n = {df!r} Hz "
                         f"(below Nyquist {fs / 2!r} Hz): increase n or widen the band")
    if lines_per_octave is None:
        k = np.arange(k_lo, k_hi + 1)
    else:
        lpo = _number("lines_per_octave", lines_per_octave, positive=True)
        count = max(2, math.ceil(lpo * math.log2(k_hi / k_lo)) + 1) if k_hi > k_lo else 1
        k = np.unique(np.rint(np.geomspace(k_lo, k_hi, count)).astype(int))
    K = k.size
    if phases == "schroeder":
        idx = np.arange(1, K + 1)
        phi = -np.pi * idx * (idx - 1) / K  # Schroeder (1970), equal amplitudes
    elif phases == "random":
        phi = np.random.default_rng(seed).uniform(-np.pi, np.pi, K)
    else:
        raise ValueError(f"phases must be 'schroeder' or 'random', got {phases!r}")
    X = np.zeros(n // 2 + 1, dtype=complex)
    X[k] = np.exp(1j * phi)
    x = np.fft.irfft(X, n)
    x *= amplitude / np.abs(x).max()
    return x, k * df


def sine_sweep(fs: float, duration_s: float, f0: float, f1: float, amplitude: float,
               method: str = "logarithmic") -> np.ndarray:
    """A swept sine from f0 to f1 Hz over duration_s s, peak ``amplitude``; sample m at t = m/fs.

    method: "logarithmic" (equal time per decade, like a network analyser's log sweep) or
    "linear" (scipy.signal.chirp). Returns shape (round(duration_s fs),).
    """
    fs = _number("fs", fs, positive=True)
    duration_s = _number("duration_s", duration_s, positive=True)
    f0 = _number("f0", f0, positive=True)
    f1 = _number("f1", f1, positive=True)
    amplitude = _number("amplitude", amplitude, positive=True)
    if max(f0, f1) > fs / 2:
        raise ValueError(f"sweep up to {max(f0, f1)!r} Hz exceeds Nyquist {fs / 2!r} Hz")
    if method not in ("logarithmic", "linear"):
        raise ValueError(f"method must be 'logarithmic' or 'linear', got {method!r}")
    n = round(duration_s * fs)
    if n < 2:
        raise ValueError(f"duration_s = {duration_s!r} s is shorter than two samples at {fs!r} Hz")
    t = np.arange(n) / fs
    return amplitude * signal.chirp(t, f0=f0, t1=t[-1], f1=f1, method=method, phi=-90.0)


# --------------------------------------------------------------------------------------------
# model fits (Sec. 3.1, Table 1)
# --------------------------------------------------------------------------------------------


def _frf_for_fit(f, H, delay_s, weights, f_range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked (omega, H with the known delay removed, weights) restricted to f_range."""
    f = _signal("f", f)
    H = _signal("H", H, complex_ok=True)
    _same_length(f=f, H=H)
    delay_s = _number("delay_s", delay_s)
    w = np.ones_like(f) if weights is None else _signal("weights", weights)
    _same_length(f=f, weights=w)
    if (w < 0).any():
        raise ValueError("weights must be >= 0")
    keep = np.ones(f.size, dtype=bool)
    if f_range is not None:
        lo, hi = (_number("f_range[0]", f_range[0]), _number("f_range[1]", f_range[1], allow_inf=True))
        keep = (f >= lo) & (f <= hi)
    f, H, w = f[keep], H[keep], w[keep]
    if (f <= 0).any():
        raise ValueError("f must be > 0 Hz for a fit (drop the DC bin)")
    if (H == 0).any():
        raise ValueError("H has zeros: no response to fit at some frequencies")
    if np.count_nonzero(w) < 3:
        raise ValueError(f"need at least 3 weighted frequency points to fit, got {np.count_nonzero(w)}")
    omega = 2 * np.pi * f
    return omega, H * np.exp(1j * omega * delay_s), w


def fit_second_order_fine(f, H, m_f: float, *, delay_s: float = 0.0, weights=None,
                          f_range: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """Fit (2)'s model H(s) = K_af / (m_f s^2 + c s + k) to a measured u_f -> x_f FRF, m_f known.

    f: Hz (N,); H: m/V complex (N,); m_f: fine moving mass, kg (Sec. 3.1). Linear least squares
    on 1/H = (m_f/K_af) s^2 + (c/K_af) s + k/K_af, each frequency weighted by |H| (relative
    error, so the high-frequency points do not dominate) times ``weights`` (e.g. coherence).
    delay_s: a known pure delay (s) removed before fitting, e.g. the sample-and-hold's Ts/2 plus
    any computation delay; left in, its phase lag is read as (negative) damping. f_range: (lo, hi) Hz to
    use, e.g. (1, 2000) to leave out the ~6 kHz mode. Returns (k in N/m, c in N s/m, K_af in N/V).
    """
    m_f = _number("m_f", m_f, positive=True)
    omega, H, w = _frf_for_fit(f, H, delay_s, weights, f_range)
    g = 1.0 / H
    rw = w * np.abs(H)
    zero = np.zeros_like(omega)
    # unknowns theta = (1/K_af, c/K_af, k/K_af); real rows: -m_f w^2 a + d, imaginary rows: w b
    A = np.vstack([np.column_stack([-m_f * omega**2, zero, np.ones_like(omega)]),
                   np.column_stack([zero, omega, zero])])
    b = np.concatenate([g.real, g.imag])
    W = np.concatenate([rw, rw])
    theta, *_ = np.linalg.lstsq(A * W[:, None], b * W, rcond=None)
    inv_K, c_over_K, k_over_K = theta
    if not np.isfinite(theta).all() or inv_K == 0:
        raise ValueError("fit is degenerate: the data do not determine K_af")
    K_af = 1.0 / inv_K
    return float(k_over_K * K_af), float(c_over_K * K_af), float(K_af)


def fit_mass_line(f, H, m_c: float, *, delay_s: float = 0.0, weights=None,
                  f_range: tuple[float, float] | None = None) -> float:
    """Fit (7)'s mass line H(s) = K_ac / (m_c s^2) to a measured u_c -> x_c FRF, m_c known.

    f: Hz (N,); H: m/V complex (N,); m_c: coarse moving mass, kg. Least squares of the relative
    complex error |K_ac g / H - 1| (g = 1/(m_c s^2)) times ``weights``; delay_s, f_range as in
    ``fit_second_order_fine`` (keep below the ~240 Hz mode, e.g. (5, 100)). Returns K_ac, N/V.
    """
    m_c = _number("m_c", m_c, positive=True)
    omega, H, w = _frf_for_fit(f, H, delay_s, weights, f_range)
    g = -1.0 / (m_c * omega**2)  # 1/(m_c s^2) at s = j omega
    rw2 = (w / np.abs(H)) ** 2
    return float(np.sum(rw2 * (g * H).real) / np.sum(rw2 * g * g))


def resonance_frequency(f, mag, f_lo: float, f_hi: float) -> float:
    """Frequency of the largest peak of ``mag`` in [f_lo, f_hi] Hz, refined by a parabola through
    log(mag) at the peak and its neighbours; nan if the maximum is at the band's edge (no peak).

    f: Hz (N,), increasing; mag: magnitude > 0 (N,), e.g. |H| or, for a mode on a mass line,
    |H| (2 pi f)^2.
    """
    f = _signal("f", f, min_len=3)
    mag = _signal("mag", mag, min_len=3)
    _same_length(f=f, mag=mag)
    f_lo = _number("f_lo", f_lo)
    f_hi = _number("f_hi", f_hi)
    idx = np.flatnonzero((f >= f_lo) & (f <= f_hi))
    if idx.size < 3:
        raise ValueError(f"fewer than 3 frequency points in [{f_lo!r}, {f_hi!r}] Hz")
    if (mag[idx] <= 0).any():
        raise ValueError("mag must be > 0")
    i = int(idx[np.argmax(mag[idx])])
    if i in (idx[0], idx[-1]):
        return math.nan
    x = f[i - 1:i + 2]
    yv = np.log(mag[i - 1:i + 2])
    a, b, _ = np.polyfit(x - x[1], yv, 2)
    return float(x[1] - b / (2 * a)) if a < 0 else float(f[i])
