"""experiments.plotting: the figures' axes in the recordings' display units (closed-form values)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from dsa_mj.units import psd_scale
from experiments.plotting import phase_deg, plot_magnitude_db, plot_phase, plot_psd, plot_signal


@pytest.fixture
def ax():
    fig, ax = plt.subplots()
    yield ax
    plt.close(fig)


def test_a_signal_is_drawn_in_its_kinds_unit_with_the_unit_in_the_label(ax):
    t = np.linspace(0.0, 1.0, 5)
    e = np.array([0.0, 3e-9, -12e-9, 2.5e-9, 0.0])
    [line] = plot_signal(ax, t, e, "error", "r - x_f", "b-", range_m=40e-9, bands_m=(30e-9, 10e-9))
    np.testing.assert_allclose(line.get_ydata(), [0.0, 3.0, -12.0, 2.5, 0.0], rtol=1e-15)
    assert ax.get_ylabel() == "r - x_f [nm]"
    assert ax.get_ylim() == pytest.approx((-40.0, 40.0))
    assert sorted(h.get_ydata()[0] for h in ax.lines[1:]) == pytest.approx([-30, -10, 10, 30])
    ax.clear()
    plot_signal(ax, t, 0.4e-3 * np.ones(5), "relative", "x_f - x_c", label="SMC")
    assert ax.get_ylabel() == "x_f - x_c [um]" and ax.lines[0].get_label() == "SMC"
    assert ax.lines[0].get_ydata()[0] == pytest.approx(400.0)


def test_a_fixed_range_clips_unless_told_to_show_what_exceeds_it(ax):
    t = np.arange(3.0)
    e = np.array([0.0, 150e-9, np.nan])
    plot_signal(ax, t, e, "error", "r - x_f", range_m=100e-9)
    assert ax.get_ylim() == pytest.approx((-100.0, 100.0))  # a magnified panel clips
    ax.clear()
    plot_signal(ax, t, e, "error", "r - x_f", range_m=100e-9, clip=False)
    assert ax.get_ylim() == pytest.approx((-157.5, 157.5))  # grows to the data (+5 %)


def test_a_psd_is_drawn_in_the_unit_squared_per_hz(ax):
    assert psd_scale("error") == (1e18, "nm^2/Hz")
    [line] = plot_psd(ax, np.array([1.0, 10.0]), np.array([1e-20, 4e-22]), "error", "PSD of r - x_f")
    np.testing.assert_allclose(line.get_ydata(), [1e-2, 4e-4], rtol=1e-15)
    assert ax.get_ylabel() == "PSD of r - x_f [nm^2/Hz]" and ax.get_yscale() == "log"


def test_a_bode_magnitude_is_drawn_in_db_re_1_unit_and_its_phase_in_deg(ax):
    f = np.array([1.0, 10.0, 100.0])
    H = np.array([1e-3, -1e-5j, -1e-7])  # m/V: -60, -100, -140 dB re 1 m/V; phase 0, -90, -180 deg
    [line] = plot_magnitude_db(ax, f, H, "m/V", "magnitude", "b-")
    np.testing.assert_allclose(line.get_ydata(), [-60.0, -100.0, -140.0], rtol=1e-14)
    assert ax.get_ylabel() == "magnitude [dB re 1 m/V]" and ax.get_xscale() == "log"
    ax.clear()
    plot_magnitude_db(ax, f, np.array([10.0, 1.0, 0.1]), "1", "|S|")  # a ratio: plain dB
    assert ax.get_ylabel() == "|S| [dB]"
    ax.clear()
    [line] = plot_phase(ax, f, phase_deg(H), "phase")
    np.testing.assert_allclose(line.get_ydata(), [0.0, -90.0, -180.0], atol=1e-12)
    assert ax.get_ylabel() == "phase [deg]"
    # unwrapped along the grid: -170 deg then +170 deg is a 20 deg step down, not 340 up
    np.testing.assert_allclose(phase_deg(np.exp(1j * np.radians([-170.0, 170.0]))), [-170.0, -190.0])
