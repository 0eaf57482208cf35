"""Seeded random processes of the rig: floor vibration (Sec. 3.3, Fig. 5) and sensor noise.

Both are generated in blocks (20000 samples: one second at 20 kHz) from their own
``numpy.random.Generator`` so a run is reproducible tick for tick from its seed, and the 20 kHz
loop only indexes a prepared array.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import signal

from dsa_mj.params import ConfigError, FloorParams

#: the warm-up is filtered in chunks of this many samples (bit-identical to one call), so that a
#: numerically unstable filter is refused as soon as it shows
WARM_UP_CHUNK = 1 << 20
#: the rms of a stable filter's output over one block stays below this many times its stationary
#: rms (for a Gaussian process, beyond all practical probability); above it the filter diverges
DIVERGENCE_FACTOR = 10.0


@functools.lru_cache(maxsize=8)
def floor_filter(p: FloorParams, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete shaping filter (b, a) from unit white noise to floor displacement shape.

    Continuous prototype: a resonant low-pass (building floor mode, ``mode_hz``, ``zeta``) times a
    2nd-order Butterworth high-pass at ``highpass_hz`` (no drift), mapped by the bilinear rule.
    Its output is scaled by :class:`FloorVibration` to the rms ``rms_m``.
    """
    wb = 2 * np.pi * p.mode_hz
    wh = 2 * np.pi * p.highpass_hz
    num = np.polymul([wb**2], [1.0, 0.0, 0.0])
    den = np.polymul([1.0, 2 * p.zeta * wb, wb**2], [1.0, np.sqrt(2) * wh, wh**2])
    b, a = signal.bilinear(num, den, fs=fs)
    return b, a


@functools.lru_cache(maxsize=8)
def _filter_rms(p: FloorParams, fs: float) -> float:
    """Output rms of ``floor_filter`` per unit-variance input: sqrt((2/fs) int_0^{fs/2} |H|^2 df)."""
    b, a = floor_filter(p, fs)
    f = np.geomspace(1e-3, fs / 2, 20000)
    _, h = signal.freqz(b, a, worN=f, fs=fs)
    return float(np.sqrt(2.0 / fs * np.trapezoid(np.abs(h) ** 2, f)))


class FloorVibration:
    """Floor displacement x_g (m) and velocity v_g (m/s) at every tick, stationary, seeded.

    The filter starts from its stationary state (a warm-up block is discarded), so there is no
    start-up transient in a short test. A filter that its transfer-function coefficients make
    numerically unstable (its poles crowd z = 1 when the high-pass or the damped mode is slow
    against fs) is refused with a one-line :class:`ConfigError` during the warm-up, instead of
    filling the run with 1e100 or NaN floor motion.
    """

    def __init__(self, p: FloorParams, fs: float, rng: np.random.Generator, block: int = 20000):
        self.fs = fs
        self.block_size = block
        self._rng = rng
        self._b, self._a = floor_filter(p, fs)
        gain_rms = _filter_rms(p, fs)
        self._scale = p.rms_m / gain_rms if gain_rms > 0 else 0.0
        self._zi = np.zeros(max(len(self._a), len(self._b)) - 1)
        # start stationary: run the filter over a warm-up of 25 time constants of its slowest pole
        warm = int(25 * fs / (2 * np.pi * min(p.highpass_hz, p.mode_hz * p.zeta)))
        bound = DIVERGENCE_FACTOR * gain_rms
        for start in range(0, warm, WARM_UP_CHUNK):
            w = self._rng.standard_normal(min(WARM_UP_CHUNK, warm - start))
            y, self._zi = signal.lfilter(self._b, self._a, w, zi=self._zi)  # unscaled: checked below
            tail = y[-block:]
            if not (np.all(np.isfinite(tail)) and math.sqrt(float(np.mean(tail * tail))) <= bound):
                raise ConfigError(
                    f"floor vibration: the shaping filter (floor.mode_hz = {p.mode_hz:g} Hz, "
                    f"zeta = {p.zeta:g}, "
                    f"highpass_hz = {p.highpass_hz:g} Hz) is numerically unstable at fs_hz = {fs:g} Hz "
                    f"(its output grows without bound); raise highpass_hz or mode_hz * zeta, or lower fs_hz")
        self._prev = 0.0
        self._x: list[float] = []
        self._v: list[float] = []
        self._i = 0

    def _filter(self, w: np.ndarray) -> np.ndarray:
        """Shape the white-noise block w, continuing the filter state."""
        y, self._zi = signal.lfilter(self._b, self._a, w, zi=self._zi)
        return y * self._scale

    def block(self) -> tuple[np.ndarray, np.ndarray]:
        """The next ``block_size`` ticks of (x_g in m, v_g in m/s), continuing the process."""
        x = self._filter(self._rng.standard_normal(self.block_size))
        xp = np.concatenate(([self._prev], x))
        self._prev = float(x[-1])
        return x, np.diff(xp) * self.fs  # backward difference: causal, O(Ts) lag only

    def next(self) -> tuple[float, float]:
        """(x_g, v_g) for the next tick (convenience; the plant uses whole blocks)."""
        if self._i >= len(self._x):
            x, v = self.block()
            self._x, self._v, self._i = x.tolist(), v.tolist(), 0
        i = self._i
        self._i = i + 1
        return self._x[i], self._v[i]


class GaussianNoise:
    """N(0, std^2) samples in blocks (std in the caller's units)."""

    def __init__(self, std: float, rng: np.random.Generator, block: int = 20000):
        self.std = std
        self.block_size = block
        self._rng = rng

    def block(self) -> np.ndarray:
        """The next ``block_size`` samples."""
        return self._rng.standard_normal(self.block_size) * self.std
