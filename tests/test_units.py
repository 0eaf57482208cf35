"""dsa_mj.units: SI values written with the prefixes people expect (closed-form examples)."""

from __future__ import annotations

import math

import pytest

from dsa_mj.units import KINDS, PREFIXES, axis_scale, db_unit, quantity, reading, si, spread, value_range


@pytest.mark.parametrize("value, unit, text", [
    (3.75e-09, "m", "3.75 nm"),
    (0.0002, "m", "200 um"),
    (0.411, "s", "411 ms"),
    (1.27, "V", "1.27 V"),
    (5e-10, "m", "500 pm"),
    (-2.5e-9, "m", "-2.50 nm"),
    (1234.0, "Hz", "1.23 kHz"),
    (250.0, "N", "250 N"),
    (9.5e5, "N/m", "950 kN/m"),
    (0.0, "m", "0 m"),
    (999.96e-9, "m", "1.00 um"),  # the rounding carries to the next prefix
    (999.4e-9, "m", "999 nm"),
    (-68.8, "dB", "-68.8 dB"),  # no prefix on dB, %, deg
    (47.9, "deg", "47.9 deg"),
    (None, "m", "-"),
    (math.nan, "m", "nan"),
])
def test_si_engineering_prefixes(value, unit, text):
    assert si(value, unit) == text


def test_si_digits_and_allowed_prefixes():
    assert si(3.14159e-3, "s", digits=5) == "3.1416 ms"
    assert si(0.05, "m", prefixes=("m",)) == "50.0 mm"
    assert si(2.0, "m", prefixes=("m",)) == "2000 mm"  # the largest allowed, however large
    assert si(3e-10, "m", prefixes=("n", "u")) == "0.300 nm"  # the smallest allowed, however small
    with pytest.raises(ValueError, match="prefix"):
        si(1.0, "m", prefixes=("x",))


@pytest.mark.parametrize("value, kind, text", [
    (3.75e-09, "error", "3.75 nm"),  # static precision
    (500e-9, "error", "500 nm"),  # errors in motion
    (2.5e-6, "error", "2.50 um"),  # Kalman error at rest
    (3e-10, "error", "0.300 nm"),  # interferometer noise: still nm
    (0.0, "error", "0 nm"),
    (4.1e-4, "relative", "410 um"),  # x_f - x_c
    (1.2e-3, "relative", "1.20 mm"),  # the +-1 mm end stop
    (0.05, "position", "50.0 mm"),  # mid travel
    (0.1, "position", "100 mm"),
    (0.411, "time", "411 ms"),
    (0.571, "time", "571 ms"),  # Table 2
    (0.0, "time", "0 ms"),
    (2.5, "time", "2.50 s"),
    (50e-6, "time", "50.0 us"),  # one tick at 20 kHz
    (1.27, "voltage", "1.27 V"),
    (0.003, "voltage", "3.00 mV"),
    (1005.0, "frequency", "1005 Hz"),  # the crossover as the paper writes it
    (6000.0, "frequency", "6000 Hz"),
    (-68.8, "gain", "-68.8 dB"),
    (47.94, "phase", "47.9 deg"),
    (0.9661, "percent", "96.6 %"),  # a ratio shown in percent
    (0.98, "percent", "98.0 %"),
    (0.38, "velocity", "0.380 m/s"),
    (0.9661, "ratio", "0.966"),
    (None, "error", "-"),
])
def test_kinds_use_the_prefixes_people_expect(value, kind, text):
    assert quantity(value, kind) == text


def test_value_ranges_share_one_prefix():
    assert value_range([12e-9, 33e-9, 20e-9], "error") == "12-33 nm"  # README's errors in motion
    assert value_range([0.007, 0.028], "time") == "7-28 ms"  # Tr1 settling, seeds 0-4
    assert value_range([4.1e-4, 5.3e-4], "relative") == "410-530 um"
    assert value_range([-5e-9, 3e-9], "error") == "-5.0 to 3.0 nm"
    assert value_range([2e-9, 2e-9], "error") == "2.0 nm"
    assert value_range([0.96, 0.98], "percent") == "96.0-98.0 %"
    assert value_range([None, math.nan], "error") == "-"
    assert value_range([0.0, 0.0], "time") == "0 ms"


def test_axis_scales_multiply_si_values_into_the_display_unit():
    assert axis_scale("error") == (1e9, "nm")
    assert axis_scale("relative") == (1e6, "um")
    assert axis_scale("position") == (1e3, "mm")
    assert axis_scale("time") == (1e3, "ms")
    assert axis_scale("voltage") == (1.0, "V")
    assert axis_scale("percent") == (100.0, "%")
    factor, unit = axis_scale("error")
    assert quantity(3.75e-9, "error") == f"{3.75e-9 * factor:.2f} {unit}"


def test_a_magnitude_in_decibels_names_its_reference():
    assert db_unit("m/V") == "dB re 1 m/V"  # 20 log10(|H| / 1 m/V), as Fig. 4 is drawn
    assert db_unit("1") == db_unit("") == db_unit("-") == "dB"  # a ratio (open loop, sensitivity)


def test_every_kind_is_consistent():
    for name, k in KINDS.items():
        assert all(p in PREFIXES for p in k.prefixes), name
        assert list(k.prefixes) == sorted(k.prefixes, key=PREFIXES.__getitem__), name
        assert k.axis in PREFIXES and (not k.prefixes or k.axis in k.prefixes), name
        assert not k.prefixes or k.zero in k.prefixes, name
    with pytest.raises(ValueError, match="unknown kind"):
        quantity(1.0, "lengthish")


@pytest.mark.parametrize("value, unit, text", [
    (2.583e-08, "m", "25.8 nm"),  # metres take n, u or m
    (1.134e-4, "m", "113 um"),
    (0.05, "m", "50.0 mm"),
    (0.0, "m", "0 nm"),
    (0.00725, "s", "7.25 ms"),  # a known unit takes its kind's prefixes
    (0.0, "s", "0 ms"),
    (0.00318, "V", "3.18 mV"),
    (6468.0, "Hz", "6468 Hz"),
    (-68.78, "dB", "-68.8 dB"),
    (0.3334, "m/s", "0.333 m/s"),
    (19.18, "N", "19.2 N"),
    (41.98, "N/m", "42.0 N/m"),  # other units: none
    (0.03459, "N s/m", "0.0346 N s/m"),
    (3.6e9, "1/s^4", "3.60e9 1/s^4"),  # beyond 1e6 without a prefix
    (0.6601, "-", "0.660"),
    (20, "-", "20"),  # ints as they are
    ("completed", "-", "completed"),
    (None, "m", "-"),
    (math.nan, "s", "nan"),
])
def test_a_reading_from_the_si_unit_alone(value, unit, text):
    assert reading(value, unit) == text


def test_a_reading_of_a_kind_overrides_the_unit():
    assert reading(0.9695, "-", "percent") == "97.0 %"
    assert reading(0.05, "m", "relative") == "50.0 mm"
    assert reading([1e-9, 2e-9], "m") == "1.00 nm, 2.00 nm"


def test_a_spread_over_seeds_is_the_median_and_the_range_in_one_prefix():
    assert spread([2.25e-8, 2.917e-8, 2.6e-8], "m") == "26.0 nm (22.5-29.2 nm)"
    assert spread([0.0072, 0.0081], "s") == "7.65 ms (7.20-8.10 ms)"  # the median of two: their mean
    assert spread([0.9661, 0.973], "-", "percent") == "97.0 % (96.6-97.3 %)"
    assert spread([4.193e-5, 4.1931e-5], "m") == "41.9 um"  # equal as written: no range
    assert spread([1e-9, math.nan], "m") == "1.00 nm (1 nan)"
    assert spread([1e-9, 3e-9, math.nan], "m") == "2.00 nm (1.00-3.00 nm, 1 nan)"
    assert spread([math.nan, math.nan], "m") == "nan"
    assert spread([None, None], "s") == "-"
    assert spread(["completed", "end_stop"], "-") == "completed, end_stop"
    assert spread(["completed"] * 5, "-") == "completed"
    assert spread([2e-9], "m") == "2.00 nm"
