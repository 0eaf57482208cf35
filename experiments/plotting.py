"""The experiments' matplotlib panels in the units people read, the recordings' own (dsa_mj.units):
r - x_f in nm, x_f - x_c in um, positions in mm, inputs in V, PSDs in nm^2/Hz, Bode magnitudes in
dB ("dB re 1 m/V" for an FRF in m/V), phases in deg, frequencies in Hz.

    plot_signal(ax, res.t, res["e"], "error", "r - x_f", "b-", range_m=40e-9, bands_m=(30e-9, 10e-9))
    plot_psd(ax, f, P, "error", "PSD of r - x_f", "b-")
    plot_magnitude_db(ax, f, H, "m/V", "magnitude", "b-")   # ylabel "magnitude [dB re 1 m/V]"
    plot_phase(ax, f, phase_deg(H), "phase", "b-")           # ylabel "phase [deg]"

Values go in SI; the axis label says the unit ("r - x_f [nm]"). ``range_m`` fixes the y range at
+-range_m (SI) as the paper's magnified panels do; with ``clip=False`` an axis whose data exceed it
grows to show them (a figure without an auto-ranged companion panel must not hide a violation).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dsa_mj.record.channels import to_db
from dsa_mj.units import axis_scale, db_unit, psd_scale

BAND_STYLE = {"color": "k", "ls": ":", "lw": 0.7}


def plot_signal(ax: Any, x: np.ndarray, y_si: np.ndarray, kind: str, quantity: str, *fmt: str,
                range_m: float | None = None, clip: bool = True, bands_m: Sequence[float] = (),
                **kwargs: Any) -> list[Any]:
    """Plot ``y_si`` (SI) against ``x`` in the display unit of ``kind``; ylabel "quantity [unit]"
    (matplotlib's own keywords, e.g. ``label`` for the legend, pass through).

    range_m: y range +-range_m (SI); clip=False widens it to the data if they exceed it.
    bands_m: dotted lines at +-each band (SI), e.g. Table 2's +-30 and +-10 nm.
    """
    scale, unit = axis_scale(kind)
    lines = ax.plot(x, np.asarray(y_si) * scale, *fmt, **kwargs)
    ax.set_ylabel(f"{quantity} [{unit}]", fontsize=8)
    if range_m:
        half = range_m * scale
        if not clip:
            finite = np.asarray(y_si)[np.isfinite(y_si)]
            if finite.size:
                half = max(half, 1.05 * float(np.max(np.abs(finite))) * scale)
        ax.set_ylim(-half, half)
    for band in bands_m:
        for sign in (1, -1):
            ax.axhline(sign * band * scale, **BAND_STYLE)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    return lines


def plot_psd(ax: Any, f: np.ndarray, p_si: np.ndarray, kind: str, quantity: str, *fmt: str,
             **kwargs: Any) -> list[Any]:
    """A power spectral density (SI, e.g. m^2/Hz) on log axes, in the kind's unit squared per Hz."""
    scale, unit = psd_scale(kind)
    lines = ax.loglog(f, np.asarray(p_si) * scale, *fmt, **kwargs)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"{quantity} [{unit}]")
    ax.grid(True, which="both", alpha=0.3)
    return lines


def phase_deg(H: np.ndarray) -> np.ndarray:
    """The phase of a frequency response in deg, unwrapped along the frequency grid (as the figures
    and the recordings show it)."""
    return np.degrees(np.unwrap(np.angle(H)))


def plot_magnitude_db(ax: Any, f: np.ndarray, magnitude: np.ndarray, unit: str, quantity: str, *fmt: str,
                      **kwargs: Any) -> list[Any]:
    """A Bode magnitude: |magnitude| (SI, in ``unit``; a complex response is taken its modulus) in
    dB re 1 unit against the frequency f (Hz, log axis); ylabel "quantity [dB re 1 m/V]" ("[dB]"
    for a ratio, unit "" or "1")."""
    lines = ax.semilogx(f, to_db(np.abs(magnitude)), *fmt, **kwargs)
    ax.set_ylabel(f"{quantity} [{db_unit(unit)}]")
    ax.grid(True, which="both", lw=0.3)
    return lines


def plot_phase(ax: Any, f: np.ndarray, phase: np.ndarray, quantity: str, *fmt: str,
               **kwargs: Any) -> list[Any]:
    """A phase (deg, e.g. :func:`phase_deg`) against the frequency f (Hz, log axis)."""
    lines = ax.semilogx(f, phase, *fmt, **kwargs)
    ax.set_ylabel(f"{quantity} [deg]")
    ax.grid(True, which="both", lw=0.3)
    return lines


def set_frequency_axis(ax: Any) -> None:
    """The x label of a frequency axis."""
    ax.set_xlabel("frequency [Hz]")


def set_time_axis(ax: Any) -> None:
    """The x label of a time axis."""
    ax.set_xlabel("time [s]")
