"""Excitation signals, closed-loop frequency responses at the excited lines, sampled-data models.

* :func:`log_lines` / :func:`multisine` / :func:`tiled`: a periodic multisine on the FFT grid of
  one period (random phases from a seed), faded in over the first period, which is discarded.
* :func:`line_response`: the joint-input-output (indirect) estimate at the excited lines,
  H = S_ey / S_eu with e the injected signal: the ratio of the cross spectra of the output and of
  the plant input with e, averaged over whole periods (rectangular window one period long, so no
  leakage: equal to ``scipy.signal.csd`` with ``window="boxcar", nperseg=period, noverlap=0``).
  Unlike the plain H1 = S_uy / S_uu, it is not biased by the noise the feedback carries into u
  (H1 tends to -1/C where the loop gain is large). Its standard error comes from the spread of the
  per-period ratios.
* :func:`zoh_response`: the response u[n] -> y[n] of a continuous state-space model behind the
  DAC's zero-order hold, sampled at the ticks (what the loop's records contain), exactly (matrix
  exponential): the half-sample delay of the hold and its droop are in the model.

Units: Hz, s, and those of the signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


def log_lines(fs: float, n: int, f_lo: float, f_hi: float, per_octave: float) -> np.ndarray:
    """FFT line indices k (line frequency k fs / n) about ``per_octave`` per octave in [f_lo, f_hi]
    Hz, rounded to the grid, duplicates dropped, DC and Nyquist never."""
    k_lo = max(1, math.ceil(f_lo * n / fs - 1e-9))
    k_hi = min(n // 2 - 1, math.floor(f_hi * n / fs + 1e-9))
    if k_hi < k_lo:
        raise ValueError(f"no FFT line in [{f_lo:g}, {f_hi:g}] Hz on a {fs / n:g} Hz grid")
    count = max(2, math.ceil(per_octave * math.log2(k_hi / k_lo)) + 1) if k_hi > k_lo else 1
    return np.unique(np.rint(np.geomspace(k_lo, k_hi, count)).astype(int))


def multisine(n: int, lines: np.ndarray, amplitudes: np.ndarray | float, seed: int = 0,
              crest_iterations: int = 30) -> np.ndarray:
    """One period (n samples) of sum_k a_k cos(2 pi l_k i / n + phi_k): random phases from ``seed``,
    then ``crest_iterations`` of the clip-and-restore crest-factor reduction (clip the peaks, keep the
    new phases, restore the amplitudes: Van der Ouderaa et al. 1988). The amplitudes are exact."""
    lines = np.asarray(lines, dtype=int)
    amp = np.broadcast_to(np.asarray(amplitudes, dtype=float), lines.shape)
    phi = np.random.default_rng(seed).uniform(-np.pi, np.pi, lines.size)
    X = np.zeros(n // 2 + 1, dtype=complex)
    X[lines] = amp * np.exp(1j * phi) * n / 2
    x = np.fft.irfft(X, n)
    for _ in range(crest_iterations):
        rms = float(np.sqrt(np.mean(x * x)))
        if rms == 0.0:
            break
        clipped = np.clip(x, -1.4 * rms, 1.4 * rms)
        phase = np.angle(np.fft.rfft(clipped)[lines])
        X[lines] = amp * np.exp(1j * phase) * n / 2
        x = np.fft.irfft(X, n)
    return x


def tiled(period: np.ndarray, periods: int) -> np.ndarray:
    """``periods`` copies of one period, the first faded in (raised cosine): it is the transient,
    discarded by :func:`line_response` (skip=1), and a step would kick the loop."""
    n = period.size
    x = np.tile(period, periods)
    x[:n] *= 0.5 * (1 - np.cos(np.pi * np.arange(n) / n))
    return x


def line_response(e: np.ndarray, u: np.ndarray, y: np.ndarray, n: int, lines: np.ndarray,
                  skip: int = 1, detrend: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """H = S_ey / S_eu at ``lines`` over the whole periods after the first ``skip``; its std error.

    e: the injected signal, u: the plant input (or any signal e excites: u = S e gives S), y: the
    output, all per tick, at least (skip + 2) periods of n samples. Returns (H, std): complex, and
    the standard error of the complex estimate (rms over real and imaginary parts together).
    detrend: remove from u and y, per period, the straight line through its first sample and the
    first of the next period (needs one sample beyond the last period). The periodic response is
    untouched (it takes the same value there); a slow wander that is not periodic (a carriage's
    tracking error drifting with the friction along the rail) would otherwise leak into every line
    with an amplitude falling only as 1/f.
    """
    size = min(e.size, u.size, y.size) - (1 if detrend else 0)
    periods = size // n - skip
    if periods < 2:
        raise ValueError(f"need at least {skip + 2} periods of {n} samples, got {size}")
    sl = slice(skip * n, (skip + periods) * n)
    ramp = np.arange(n) / n

    def dft(x: np.ndarray, trend: bool = False) -> np.ndarray:
        seg = np.asarray(x[sl], dtype=float).reshape(periods, n)
        if trend:
            ends = np.asarray(x[skip * n + n:(skip + periods) * n + 1:n], dtype=float)
            seg = seg - seg[:, :1] - (ends - seg[:, 0])[:, None] * ramp[None, :]
        return np.fft.rfft(seg, axis=1)[:, lines]

    E, U, Y = dft(e), dft(u, detrend), dft(y, detrend)
    s_ey = (np.conj(E) * Y).mean(axis=0)
    s_eu = (np.conj(E) * U).mean(axis=0)
    H = s_ey / s_eu
    Hp = Y / U
    # standard error of the complex mean: the rms of the per-period deviations / sqrt(periods)
    std = np.sqrt((np.abs(Hp - H) ** 2).sum(axis=0) / (periods - 1) / periods)
    return H, std


def noise_between_lines(x: np.ndarray, n: int, lines: np.ndarray, skip: int = 1) -> np.ndarray:
    """Amplitude of x on the unexcited FFT bins next to each line (mean |X| of the neighbours),
    per period, in the units of the DFT of x: a line's signal-to-noise ratio is |X_k| / this."""
    periods = x.size // n - skip
    X = np.fft.rfft(np.asarray(x[skip * n:(skip + periods) * n], dtype=float).reshape(periods, n), axis=1)
    mag = np.abs(X.mean(axis=0))
    free = np.ones(mag.size, bool)
    free[lines] = False
    free[0] = False
    idx = np.flatnonzero(free)
    near = np.searchsorted(idx, lines)
    lo, hi = idx[np.clip(near - 1, 0, idx.size - 1)], idx[np.clip(near, 0, idx.size - 1)]
    return 0.5 * (mag[lo] + mag[hi])


def zoh_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, f_hz: np.ndarray, fs: float) -> np.ndarray:
    """u[n] -> y[n] of the continuous x' = A x + B u, y = C x (single input, single output) behind a
    zero-order hold, sampled at fs (Hz): H(z) = C (zI - Ad)^-1 Bd with [Ad Bd; 0 1] = expm([A B; 0 0] Ts).

    Build A in physical coordinates (masses, springs): a transfer function's companion form is too
    ill-conditioned for the coarse stage's sixth-order models (cont2discrete's answer then jumps by
    tens of percent for a 1e-8 change of a damping ratio).
    """
    A, B, C = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C))
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A, B.reshape(n, 1)
    E = expm(M / fs)
    Ad, Bd = E[:n, :n], E[:n, n]
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) / fs)
    rhs = np.broadcast_to(Bd, (z.size, n))[..., None]
    X = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - Ad[None], rhs)
    return (C.reshape(1, n) @ X)[:, 0, 0]


@dataclass(frozen=True)
class Frf:
    """A measured frequency response at its excited lines: f_hz (Hz), H (complex), H_std (its
    standard error, see :func:`line_response`)."""

    f_hz: np.ndarray
    H: np.ndarray
    H_std: np.ndarray
