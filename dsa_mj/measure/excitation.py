"""Excitation: the periodic multisine, the "network analyser" source of every frequency response.

* :class:`Lines`: the excited lines on the FFT grid of one period of n samples at fs Hz (line k at
  k fs / n Hz; never DC, never Nyquist): every line of a band, about so many per octave, or the
  lines nearest given frequencies.
* :func:`multisine`: one period of sum_k a_k cos(2 pi k i / n + phi_k) on those lines, with
  Schroeder phases (low crest factor, deterministic), seeded random phases (:func:`random_phases`,
  optionally improved by clipping), or phases of the caller's; exact line amplitudes, or equal
  lines scaled to a peak.
* :func:`tiled`: whole periods of it, the first faded in (the transient the estimator skips).
* :func:`line_phasors` / :func:`periodic_signal`: a period's complex line amplitudes and back (what
  a known linear response does to the excitation's peak).

Because every line is on the FFT grid of one period, the DFT of each whole period of the response
holds the response at the lines with no leakage (dsa_mj/measure/frf.py). Units: those of the
excitation (V, m); fs in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dsa_mj.measure.checks import as_count, as_number, as_signal


@dataclass(frozen=True, eq=False)
class Lines:
    """Excited lines on the FFT grid of one period: ``k`` the FFT indices (increasing, 1 to
    (n - 1) // 2), ``n`` the period in samples, ``fs`` the sample rate in Hz."""

    fs: float
    n: int
    k: np.ndarray

    def __post_init__(self) -> None:
        as_number("fs", self.fs, positive=True)
        as_count("n", self.n, 4)
        k = np.asarray(self.k)
        object.__setattr__(self, "k", k)
        if k.ndim != 1 or k.size == 0 or not np.issubdtype(k.dtype, np.integer):
            raise ValueError(f"k must be a non-empty 1-D array of FFT indices, got {self.k!r}")
        if k[0] < 1 or k[-1] > (self.n - 1) // 2 or (np.diff(k) <= 0).any():
            raise ValueError(f"k must increase within 1..{(self.n - 1) // 2} (DC and Nyquist never), got {k}")

    @property
    def f_hz(self) -> np.ndarray:
        """The lines' frequencies, Hz."""
        return self.k * self.fs / self.n

    @property
    def count(self) -> int:
        """The number of lines."""
        return int(self.k.size)

    @classmethod
    def band(cls, fs: float, n: int, f_lo: float, f_hi: float, per_octave: float | None = None) -> Lines:
        """The lines in [f_lo, f_hi] Hz: every one, or about ``per_octave`` log-spaced per octave
        (rounded to the grid, duplicates dropped: the low octaves need a fine grid for many lines)."""
        fs = as_number("fs", fs, positive=True)
        n = as_count("n", n, 4)
        f_lo = as_number("f_lo", f_lo, positive=True)
        f_hi = as_number("f_hi", f_hi, positive=True)
        if f_hi < f_lo:
            raise ValueError(f"f_hi = {f_hi!r} Hz is below f_lo = {f_lo!r} Hz")
        k_lo = max(1, math.ceil(f_lo * n / fs - 1e-9))
        k_hi = min((n - 1) // 2, math.floor(f_hi * n / fs + 1e-9))
        if k_hi < k_lo:
            raise ValueError(f"no FFT line in [{f_lo:g}, {f_hi:g}] Hz on a {fs / n:g} Hz grid "
                             f"(below Nyquist {fs / 2:g} Hz): increase n or widen the band")
        if per_octave is None:
            return cls(fs, n, np.arange(k_lo, k_hi + 1))
        per_octave = as_number("per_octave", per_octave, positive=True)
        count = max(2, math.ceil(per_octave * math.log2(k_hi / k_lo)) + 1) if k_hi > k_lo else 1
        return cls(fs, n, np.unique(np.rint(np.geomspace(k_lo, k_hi, count)).astype(int)))

    @classmethod
    def nearest(cls, fs: float, n: int, f_hz) -> Lines:
        """The grid lines nearest ``f_hz`` (Hz), duplicates dropped, DC and Nyquist moved inside."""
        f_hz = as_signal("f_hz", f_hz)
        n = as_count("n", n, 4)
        k = np.rint(f_hz * n / as_number("fs", fs, positive=True)).astype(int)
        return cls(fs, n, np.unique(np.clip(k, 1, (n - 1) // 2)))


def schroeder_phases(count: int) -> np.ndarray:
    """Schroeder's phases (1970) for ``count`` equal lines, rad: a low crest factor, deterministic."""
    idx = np.arange(1, count + 1)
    return -np.pi * idx * (idx - 1) / count


def random_phases(count: int, seed: int) -> np.ndarray:
    """``count`` phases uniform in [-pi, pi) rad from ``seed``."""
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, count)


def multisine(lines: Lines, amplitude=None, phases="schroeder", *, peak: float | None = None,
              crest_iterations: int = 0) -> np.ndarray:
    """One period (``lines.n`` samples) of sum_k a_k cos(2 pi k i / n + phi_k) over ``lines``.

    amplitude: a_k, one value or one per line (units of the excitation), exact in the result; or
    peak instead: equal lines, the result scaled to max |x| = peak. phases: "schroeder"
    (:func:`schroeder_phases`) or phi_k, rad, one per line (e.g. :func:`random_phases`).
    crest_iterations: that many rounds of clip-and-restore crest-factor reduction (clip the peaks
    at 1.4 rms, keep the new phases, restore the amplitudes: Van der Ouderaa et al. 1988).

    Tile it (:func:`tiled`) for several periods and discard the first: the lines then fall exactly
    on the FFT bins of every later period (dsa_mj.measure.frf.periodic_frf).
    """
    if (amplitude is None) == (peak is None):
        raise ValueError("give exactly one of amplitude (per line) and peak (of the period)")
    n, k = lines.n, lines.k
    if isinstance(phases, str):
        if phases != "schroeder":
            raise ValueError(f"phases must be 'schroeder' or one value per line (rad), got {phases!r}")
        phases = schroeder_phases(lines.count)
    phi = as_signal("phases", phases)
    if phi.size != lines.count:
        raise ValueError(f"phases needs one value per line ({lines.count}), got {phi.size}")
    crest_iterations = as_count("crest_iterations", crest_iterations, 0)
    if peak is not None:
        peak = as_number("peak", peak, positive=True)
        amp = None
    else:
        amp = np.broadcast_to(np.asarray(amplitude, dtype=float), k.shape)
    X = np.zeros(n // 2 + 1, dtype=complex)

    def place(phase: np.ndarray) -> None:
        X[k] = np.exp(1j * phase) if amp is None else amp * np.exp(1j * phase) * n / 2

    place(phi)
    x = np.fft.irfft(X, n)
    for _ in range(crest_iterations):
        rms = float(np.sqrt(np.mean(x * x)))
        if rms == 0.0:
            break
        place(np.angle(np.fft.rfft(np.clip(x, -1.4 * rms, 1.4 * rms))[k]))
        x = np.fft.irfft(X, n)
    if peak is not None:
        x *= peak / np.abs(x).max()
    return x


def tiled(period: np.ndarray, periods: int) -> np.ndarray:
    """``periods`` copies of one period, the first faded in (raised cosine): it is the transient,
    discarded by the estimator (skip=1), and a step would kick the loop."""
    n = period.size
    x = np.tile(period, periods)
    x[:n] *= 0.5 * (1 - np.cos(np.pi * np.arange(n) / n))
    return x


def line_phasors(x: np.ndarray, lines: Lines) -> np.ndarray:
    """The complex amplitudes P_k of one period x = sum_k Re(P_k e^{2 pi j k i / n}) at ``lines``."""
    return np.fft.rfft(x)[lines.k] * 2 / lines.n


def periodic_signal(lines: Lines, phasors: np.ndarray) -> np.ndarray:
    """One period sum_k Re(P_k e^{2 pi j k i / n}) of the complex line amplitudes ``phasors``."""
    X = np.zeros(lines.n // 2 + 1, dtype=complex)
    X[lines.k] = phasors * lines.n / 2
    return np.fft.irfft(X, lines.n)
