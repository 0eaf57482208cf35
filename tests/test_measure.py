"""The measurement toolkit (dsa_mj/measure) on synthetic signals whose answers are known in closed form."""

import math

import numpy as np
import pytest
from scipy import signal

from dsa_mj.measure.excitation import Lines, line_phasors, multisine, periodic_signal, random_phases, tiled
from dsa_mj.measure.fit import fit_mass_line, fit_second_order_fine, resonance_frequency
from dsa_mj.measure.frf import noise_floor, periodic_frf, welch_frf
from dsa_mj.measure.spectra import band_power, power_fraction_below, psd
from dsa_mj.measure.timedomain import max_abs, peak_to_peak, positioning_time, settling_time, within

FS = 20_000.0  # Hz, the rig's sample rate (any rate would do for these checks)
TS = 1 / FS


def complex_noise(rng, n, rel):
    """Relative complex noise of rms ``rel``."""
    return rel * (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / math.sqrt(2)


# -- settling and positioning time --------------------------------------------------------------


def test_settling_of_an_exponential_decay():
    tau, e0, band, t_arr = 5e-3, 1e-6, 10e-9, 0.02
    t = np.arange(round(0.12 * FS)) * TS
    e = np.where(t < t_arr, 5 * e0, e0 * np.exp(-(t - t_arr) / tau))
    exact = tau * math.log(e0 / band)  # |e| = band at t_arr + tau ln(e0/band) = 23.0 ms after arrival
    ts = settling_time(t, e, band, t_arr)
    assert exact <= ts <= exact + TS  # first sample inside, never optimistic
    # negative errors settle the same way (|e|)
    assert settling_time(t, -e, band, t_arr) == ts
    # travel time plus settling
    assert positioning_time(t, e, band, t_start=0.005, t_arrival=t_arr) == pytest.approx(t_arr - 0.005 + ts)


def test_settling_counts_the_final_entry_when_the_signal_reenters_the_band():
    band, t_arr = 30e-9, 0.01
    t = np.arange(round(0.1 * FS)) * TS
    e = np.full(t.size, 5e-9)
    e[(t >= 0.03) & (t < 0.04)] = 50e-9  # leaves the band for 10 ms, comes back at 40 ms
    e[(t >= 0.05) & (t < 0.052)] = -31e-9  # and briefly once more, until 52 ms
    assert settling_time(t, e, band, t_arr) == pytest.approx(0.052 - t_arr, abs=1e-12)
    e[np.argmin(np.abs(t - 0.07))] = np.nan  # a lost sample counts as outside
    assert settling_time(t, e, band, t_arr) == pytest.approx(0.07 + TS - t_arr, abs=1e-12)


def test_settling_inside_at_arrival_and_never_settling():
    t = np.arange(1000) * TS
    e = np.where(t < 0.02, 1e-6, 1e-9)  # outside only before arrival
    assert settling_time(t, e, 10e-9, t_arrival=0.025) == 0.0
    assert settling_time(t, e, 10e-9, t_arrival=0.02) == 0.0  # the sample at t_arrival is inside
    e[-1] = 20e-9
    assert math.isnan(settling_time(t, e, 10e-9, t_arrival=0.025))
    assert math.isnan(positioning_time(t, e, 10e-9, 0.0, 0.025))
    # on a band boundary counts as inside
    assert settling_time(t, np.full(t.size, 10e-9), 10e-9, 0.0) == 0.0


COUNT_M = 1.25e-9  # the interferometer's resolution (models/dsa.xml)


def _measured_error(r_m: float, counts: np.ndarray) -> np.ndarray:
    """r - x_f with x_f = r - counts x COUNT_M measured like the plant (whole counts: rint(x/res) res)."""
    return r_m - np.rint((r_m - counts * COUNT_M) / COUNT_M) * COUNT_M


def test_a_quantised_error_exactly_on_the_band_is_inside_it():
    # fastest_move, evaluation seed 4: one sample of exactly 8 counts (10 nm) after arrival at 100 mm
    # read 1.0000000009e-8 m and cost 15.8 ms of +-10 nm settling; it is on the band, so inside
    counts = np.zeros(400)
    counts[:40] = 30  # in motion, outside
    counts[100] = 8
    e = _measured_error(0.1, counts)
    t = np.arange(counts.size) * TS
    assert e[100] > 10e-9  # a plain |e| <= 10e-9 would put it outside: the float rounding
    t_arr = t[40]
    assert settling_time(t, e, 10e-9, t_arr) == 0.0
    assert positioning_time(t, e, 10e-9, 0.0, t_arr) == t_arr
    for n in (-8, 8, 24):  # either sign, other positions along the travel, the +-30 nm band (24 counts)
        for r in (0.0, 0.05, 0.1, 0.3):
            c = counts.copy()
            c[100] = n
            band = 30e-9 if abs(n) == 24 else 10e-9
            assert settling_time(t, _measured_error(r, c), band, t_arr) == 0.0, (n, r)
    counts[100] = 9  # one count more is outside: settled from the next sample
    assert settling_time(t, _measured_error(0.1, counts), 10e-9, t_arr) == pytest.approx(t[101] - t_arr)


def test_within_takes_a_quantised_value_on_the_bound_and_not_one_count_more():
    x = 0.1 - np.rint((0.1 - np.arange(-2, 3) * COUNT_M) / COUNT_M) * COUNT_M  # 4 counts pp
    assert peak_to_peak(x) != 5e-9 and within(peak_to_peak(x), 5e-9)  # 5 nm pp (Sec. 5.2), rounded
    assert not within(5 * COUNT_M, 5e-9) and not within(math.nan, 5e-9)
    assert within(np.array([9.99e-9, 1e-8, 1.25e-8]), 1e-8).tolist() == [True, True, False]
    # 8 counts (10 nm) anywhere on a 1 m travel (whole counts): the rounding reaches 1.6e-8 of the band
    r = np.linspace(0.0, 1.0, 20001)
    for n in (8, -8):
        assert within(np.abs(_measured_error(r, n)), 10e-9).all()
        assert not within(np.abs(_measured_error(r, n + np.sign(n))), 10e-9).any()


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.arange(5.0), np.zeros(4), 1.0, 1.0), "same length"),
        ((np.arange(5.0), np.zeros(5), 0.0, 1.0), "band"),
        ((np.arange(5.0), np.zeros(5), 1.0, 7.0), "outside the record"),
        ((np.array([0.0, 1.0, 1.0]), np.zeros(3), 1.0, 0.5), "strictly increasing"),
        ((np.arange(5.0), np.array([0, 0, np.inf, 0, 0]), 1.0, 0.5), "inf"),
        ((np.zeros((2, 2)), np.zeros((2, 2)), 1.0, 0.0), "1-D"),
    ],
)
def test_settling_rejects_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        settling_time(*args)


def test_positioning_time_rejects_arrival_before_start():
    with pytest.raises(ValueError, match="before t_start"):
        positioning_time(np.arange(5.0), np.zeros(5), 1.0, t_start=2.0, t_arrival=1.0)


# -- peak values ---------------------------------------------------------------------------------


def test_peak_to_peak_and_max_abs_of_a_sine():
    A, f = 1.25e-9, 50.0  # the period is 400 samples: the peaks fall on samples
    t = np.arange(round(0.1 * FS)) * TS
    x = 3e-9 + A * np.sin(2 * np.pi * f * t)
    assert peak_to_peak(x) == pytest.approx(2 * A, rel=1e-9)
    assert max_abs(x - 3e-9) == pytest.approx(A, rel=1e-9)
    assert max_abs(-x) == pytest.approx(3e-9 + A, rel=1e-9)
    with pytest.raises(ValueError, match="nan"):
        peak_to_peak(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="at least 1"):
        max_abs(np.array([]))


# -- spectra -------------------------------------------------------------------------------------


def test_psd_band_power_of_sines_in_noise_obeys_parseval():
    rng = np.random.default_rng(0)
    t = np.arange(round(4.0 * FS)) * TS
    A1, A2, sigma = 100e-9, 30e-9, 5e-9
    x = A1 * np.sin(2 * np.pi * 50 * t) + A2 * np.sin(2 * np.pi * 300 * t + 1.0)
    x += sigma * rng.standard_normal(t.size)
    f, pxx = psd(x, FS, nperseg=8192)
    assert f[1] - f[0] == pytest.approx(FS / 8192) and f[-1] == pytest.approx(FS / 2)
    white = sigma**2 / (FS / 2)  # one-sided density of the noise, m^2/Hz
    assert band_power(f, pxx, 40, 60) == pytest.approx(A1**2 / 2 + 20 * white, rel=0.01)
    assert band_power(f, pxx, 290, 310) == pytest.approx(A2**2 / 2 + 20 * white, rel=0.01)
    assert band_power(f, pxx, 1000, 9000) == pytest.approx(8000 * white, rel=0.02)
    assert band_power(f, pxx, 0, math.inf) == pytest.approx(A1**2 / 2 + A2**2 / 2 + sigma**2, rel=0.01)


def test_psd_sums_exactly_to_the_mean_square_for_a_single_rectangular_segment():
    x = np.random.default_rng(1).standard_normal(1000)
    f, pxx = psd(x, FS, nperseg=1000, window="boxcar")
    assert band_power(f, pxx, 0, math.inf) == pytest.approx(np.var(x), rel=1e-12)


def test_power_fraction_below_a_cut():
    t = np.arange(round(2.0 * FS)) * TS
    A1, A2 = 2.0, 1.0
    x = A1 * np.sin(2 * np.pi * 20 * t) + A2 * np.sin(2 * np.pi * 200 * t)
    expected = A1**2 / (A1**2 + A2**2)  # 0.8
    assert power_fraction_below(x, FS, 80.0) == pytest.approx(expected, abs=1e-3)
    assert power_fraction_below(x, FS, 1000.0) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="no power"):
        power_fraction_below(np.ones(1000), FS, 80.0)


def test_band_power_rejects_bad_grids():
    with pytest.raises(ValueError, match="uniformly spaced"):
        band_power(np.array([0.0, 1.0, 3.0]), np.ones(3), 0, 2)
    with pytest.raises(ValueError, match="below f_lo"):
        band_power(np.arange(3.0), np.ones(3), 2, 1)
    with pytest.raises(ValueError, match="exceeds the record"):
        psd(np.ones(10), FS, nperseg=11)


# -- frequency responses -------------------------------------------------------------------------

# a lightly damped discrete second-order system: poles at 0.98 exp(+-0.1 j), ~320 Hz at 20 kHz
B_RES = np.array([0.0, 0.02, 0.01])
A_RES = np.poly([0.98 * np.exp(0.1j), 0.98 * np.exp(-0.1j)]).real


def test_h1_estimate_recovers_an_lfilter_system():
    rng = np.random.default_rng(2)
    u = rng.standard_normal(2**17)
    y = signal.lfilter(B_RES, A_RES, u)
    frf = welch_frf(u, y, FS, nperseg=4096)
    f, H = frf.f_hz, frf.H
    _, H_true = signal.freqz(B_RES, A_RES, worN=f, fs=FS)
    band = (f > 10) & (f < 9000)
    # near the resonance, output of input from outside a segment leaks in: ~ decay time / nperseg
    decay = 1 / (1 - 0.98)  # samples
    assert np.max(np.abs(H / H_true - 1)[band]) < 2 * decay / 4096
    assert np.median(np.abs(H / H_true - 1)[band]) < 1e-3
    assert frf.coherence[band].min() > 0.99  # noise-free: the output is all explained by the input


def test_h1_standard_error_is_the_scatter_of_the_estimate():
    """Output noise on a smooth system: |H - H_true| / H_std is the modulus of a unit complex
    Gaussian, rms 1 over the bins (Bendat & Piersol's random error)."""
    rng = np.random.default_rng(6)
    b, a = [0.0, 0.5], [1.0, -0.5]  # one real pole: no leakage bias to speak of
    u = rng.standard_normal(2**16)
    y = signal.lfilter(b, a, u) + 0.5 * rng.standard_normal(u.size)
    frf = welch_frf(u, y, FS, nperseg=1024)
    _, H_true = signal.freqz(b, a, worN=frf.f_hz, fs=FS)
    band = (frf.f_hz > 100) & (frf.f_hz < 9000)
    ratio = np.abs(frf.H - H_true)[band] / frf.H_std[band]
    assert 0.8 < math.sqrt(np.mean(ratio**2)) < 1.25


def test_the_periodic_estimate_is_unbiased_in_closed_loop_where_h1_is_not():
    rng = np.random.default_rng(2)
    b_g, a_g, k_c = np.array([0.0, 0.1, 0.05]), np.array([1.0, -1.6, 0.7]), 2.0  # plant G, gain C
    lines = Lines.band(FS, 512, 50.0, 2000.0)
    e = tiled(multisine(lines, 0.1, random_phases(lines.count, 1)), 257)  # excitation added to u
    v = 0.2 * rng.standard_normal(e.size)  # output noise, fed back through C
    den = a_g + k_c * b_g  # 1 + C G
    u = signal.lfilter(a_g, den, e - k_c * v)  # u = S (e - C v)
    y = signal.lfilter(b_g, den, e) + signal.lfilter(a_g, den, v)  # y = G S e + S v
    assert np.allclose(y, signal.lfilter(b_g, a_g, u) + v)  # the loop really is y = G u + v
    frf = periodic_frf(u, y, lines)
    _, G = signal.freqz(b_g, a_g, worN=lines.f_hz, fs=FS)
    assert np.all(np.abs(frf.H - G) < 4 * frf.H_std) and np.max(np.abs(frf.H / G - 1)) < 0.06
    assert frf.coherence.min() > 0.8
    h1 = welch_frf(u[512:], y[512:], FS, nperseg=512)
    assert np.median(np.abs(h1.H[lines.k] / G - 1)) > 0.1  # the direct estimate is pulled towards -1/C


def test_multisine_is_flat_on_its_lines_with_the_requested_peak():
    n = 4000  # 5 Hz grid
    lines = Lines.band(FS, n, 20.0, 2000.0)
    x = multisine(lines, peak=0.5)
    assert x.shape == (n,) and np.max(np.abs(x)) == pytest.approx(0.5, rel=1e-12)
    f_lines = lines.f_hz
    assert f_lines[0] == 20.0 and f_lines[-1] == 2000.0 and np.allclose(np.diff(f_lines), FS / n)
    X = np.abs(np.fft.rfft(x))
    k = np.rint(f_lines * n / FS).astype(int)
    assert np.ptp(X[k]) <= 1e-9 * X[k].max()
    off = np.ones(X.size, bool)
    off[k] = False
    assert X[off].max() <= 1e-9 * X[k].max()
    crest = np.max(np.abs(x)) / np.sqrt(np.mean(x**2))
    xr = multisine(lines, peak=0.5, phases=random_phases(lines.count, 3))
    assert crest < 2.0 < np.max(np.abs(xr)) / np.sqrt(np.mean(xr**2))  # Schroeder beats random phases
    assert np.array_equal(xr, multisine(lines, peak=0.5, phases=random_phases(lines.count, 3)))
    # clip-and-restore lowers the crest factor of random phases and keeps the amplitudes exact
    xc = multisine(lines, 0.1, random_phases(lines.count, 3), crest_iterations=30)
    assert np.max(np.abs(xc)) / np.sqrt(np.mean(xc**2)) < np.max(np.abs(xr)) / np.sqrt(np.mean(xr**2))
    np.testing.assert_allclose(np.abs(line_phasors(xc, lines)), 0.1, rtol=1e-12)


def test_multisine_log_spaced_lines():
    n = 200_000  # 0.1 Hz grid
    f_lines = Lines.band(FS, n, 1.0, 1024.0, per_octave=8).f_hz
    assert f_lines[0] == pytest.approx(1.0) and f_lines[-1] == pytest.approx(1024.0)
    ratios = f_lines[1:] / f_lines[:-1]
    assert ratios[-20:] == pytest.approx(2 ** (1 / 8), rel=1e-3)  # where the grid is fine enough
    assert f_lines.size <= 10 * 8 + 1 and np.all(ratios > 1)
    assert np.allclose(f_lines * n / FS, np.rint(f_lines * n / FS))


def test_every_line_of_the_multisine_is_on_the_fft_grid_and_the_estimate_is_the_dlti_response():
    """One period's DFT holds exactly the requested lines (amplitude and phase) and nothing else; the
    estimator then returns a discrete-time system's response (scipy.signal.dlti, closed form) to
    rounding, and with output noise its standard error shrinks as 1 / sqrt(periods)."""
    n = 2000  # 10 Hz grid
    lines = Lines.band(FS, n, 10.0, 9000.0, per_octave=6)
    amp = np.linspace(0.2, 1.0, lines.count)
    phi = random_phases(lines.count, 5)
    x = multisine(lines, amp, phi)
    X = np.fft.rfft(x) * 2 / n
    np.testing.assert_allclose(X[lines.k], amp * np.exp(1j * phi), rtol=0, atol=1e-12)
    off = np.ones(X.size, bool)
    off[lines.k] = False
    assert np.max(np.abs(X[off])) < 1e-12
    np.testing.assert_allclose(periodic_signal(lines, line_phasors(x, lines)), x, rtol=0, atol=1e-12)

    system = signal.dlti(B_RES[1:], A_RES, dt=TS)  # the same z^-1 (0.02 + 0.01 z^-1) / A
    _, H_true = system.freqresp(w=2 * np.pi * lines.f_hz * TS)  # w in rad/sample
    u = np.tile(x, 5)  # from rest: the first period is the transient, 0.98^2000 ~ 3e-18 left at its end
    y = signal.dlsim(system, u)[1][:, 0]
    frf = periodic_frf(u, y, lines)
    np.testing.assert_array_equal(frf.f_hz, lines.f_hz)
    assert np.max(np.abs(frf.H / H_true - 1)) < 1e-9
    assert np.max(frf.H_std / np.abs(H_true)) < 1e-9 and frf.coherence.min() > 1 - 1e-12

    rng = np.random.default_rng(7)
    rms_std = []
    for periods in (4, 16, 64):
        u = np.tile(x, periods + 1)
        y = signal.dlsim(system, u)[1][:, 0] + 0.05 * rng.standard_normal(u.size)
        frf = periodic_frf(u, y, lines)
        assert np.all(np.abs(frf.H - H_true) < 5 * frf.H_std)
        rms_std.append(math.sqrt(np.mean(frf.H_std**2)))
    assert rms_std[0] / rms_std[1] == pytest.approx(2.0, rel=0.2)
    assert rms_std[1] / rms_std[2] == pytest.approx(2.0, rel=0.1)


def test_the_noise_floor_of_white_output_noise_is_its_line_amplitude():
    """y white (sigma) with no response: its per-period DFT has E|Y_k|^2 = n sigma^2 on every bin, a
    line of amplitude a has |U_k| = a n / 2, so the floor is 2 sigma / (a sqrt(n))."""
    n, a, sigma = 1000, 0.3, 0.01
    lines = Lines.band(FS, n, 100.0, 5000.0, per_octave=3)
    u = tiled(multisine(lines, a), 201)
    y = sigma * np.random.default_rng(8).standard_normal(u.size)
    floor = noise_floor(u, y, lines)
    np.testing.assert_allclose(floor, 2 * sigma / (a * math.sqrt(n)), rtol=0.12)


def test_periodic_estimate_and_multisine_reject_bad_input():
    lines = Lines.band(FS, 1000, 100.0, 2000.0)
    u = tiled(multisine(lines, 1.0), 4)
    with pytest.raises(ValueError, match="periods"):
        periodic_frf(u, u, lines, skip=4)
    with pytest.raises(ValueError, match="same length"):
        periodic_frf(u, u[:-1], lines)
    with pytest.raises(ValueError, match="no power"):
        periodic_frf(np.zeros(u.size), u, lines)
    assert np.isnan(periodic_frf(u[:2000], u[:2000], lines).H_std).all()  # one period: no spread
    with pytest.raises(ValueError, match="no FFT line"):
        Lines.band(FS, 100, 10.0, 20.0)  # 200 Hz grid
    with pytest.raises(ValueError, match="DC and Nyquist"):
        Lines(FS, 100, np.array([0, 3]))
    with pytest.raises(ValueError, match="DC and Nyquist"):
        Lines(FS, 100, np.array([3, 50]))
    with pytest.raises(ValueError, match="peak"):
        multisine(lines, 1.0, peak=1.0)
    with pytest.raises(ValueError, match="peak"):
        multisine(lines, peak=0.0)
    with pytest.raises(ValueError, match="phases"):
        multisine(lines, 1.0, phases="zero")
    with pytest.raises(ValueError, match="one value per line"):
        multisine(lines, 1.0, phases=np.zeros(3))


# -- fits -------------------------------------------------------------------------------------------

M_F, K, C, K_AF = 0.7e-3, 42.0, 3.5e-2, 2.59e-2  # Table 1 and Sec. 3.1, typed here independently
M_C, K_AC = 8.5, 51.0


def fine_frf(f):
    s = 2j * np.pi * f
    return K_AF / (M_F * s**2 + C * s + K)  # (2)


def test_fit_second_order_fine_exact_and_noisy():
    f = np.geomspace(1.0, 2000.0, 200)
    H = fine_frf(f)
    k, c, K_af = fit_second_order_fine(f, H, M_F)
    assert (k, c, K_af) == pytest.approx((K, C, K_AF), rel=1e-9)
    # 1 % complex noise: tolerances are ~4 standard deviations of the estimator (0.05 %, 0.27 %, 0.06 %)
    Hn = H * (1 + complex_noise(np.random.default_rng(4), f.size, 0.01))
    k, c, K_af = fit_second_order_fine(f, Hn, M_F)
    assert k == pytest.approx(K, rel=2e-3)
    assert c == pytest.approx(C, rel=1.2e-2)
    assert K_af == pytest.approx(K_AF, rel=2.5e-3)


def test_fit_second_order_fine_removes_a_known_delay_and_ignores_out_of_range_points():
    f = np.geomspace(1.0, 8000.0, 300)
    tau = 25e-6  # half a sample at 20 kHz
    H = fine_frf(f) * np.exp(-2j * np.pi * f * tau)
    H[f > 4000] *= 3.0  # a "second mode" the fit must not see
    k, c, K_af = fit_second_order_fine(f, H, M_F, delay_s=tau, f_range=(1.0, 2000.0))
    assert (k, c, K_af) == pytest.approx((K, C, K_AF), rel=1e-9)
    _, c_biased, _ = fit_second_order_fine(f, H, M_F, f_range=(1.0, 2000.0))
    assert abs(c_biased / C - 1) > 0.01  # without the delay, damping is misread


def test_fit_mass_line():
    f = np.geomspace(5.0, 100.0, 50)
    s = 2j * np.pi * f
    H = K_AC / (M_C * s**2)  # (7)
    assert fit_mass_line(f, H, M_C) == pytest.approx(K_AC, rel=1e-12)
    Hn = H * (1 + complex_noise(np.random.default_rng(5), f.size, 0.01))
    assert fit_mass_line(f, Hn, M_C) == pytest.approx(K_AC, rel=4e-3)  # ~4 sigma (0.1 %)
    # a weighted-out point does not count
    Hw = H.copy()
    Hw[10] *= 10
    w = np.ones(f.size)
    w[10] = 0
    assert fit_mass_line(f, Hw, M_C, weights=w) == pytest.approx(K_AC, rel=1e-12)


def test_fits_reject_bad_input():
    f = np.geomspace(1.0, 100.0, 10)
    H = fine_frf(f)
    with pytest.raises(ValueError, match="m_f"):
        fit_second_order_fine(f, H, 0.0)
    with pytest.raises(ValueError, match="same length"):
        fit_second_order_fine(f, H[:-1], M_F)
    with pytest.raises(ValueError, match="> 0 Hz"):
        fit_second_order_fine(np.r_[0.0, f], np.r_[H[0], H], M_F)
    with pytest.raises(ValueError, match="at least 3"):
        fit_mass_line(f, H, M_C, f_range=(1.0, 2.0))
    with pytest.raises(ValueError, match="nan"):
        fit_mass_line(f, np.where(f > 50, np.nan, H), M_C)


def test_resonance_frequency_of_a_mode():
    fn, zeta = 240.0, 0.02
    f = np.arange(1.0, 1000.0, 1.0)
    s = 2j * np.pi * f
    wn = 2 * np.pi * fn
    H = wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)
    f_peak = fn * math.sqrt(1 - 2 * zeta**2)  # peak of |H| of a second-order system
    assert resonance_frequency(f, np.abs(H), 100, 400) == pytest.approx(f_peak, abs=0.05)
    assert math.isnan(resonance_frequency(f, np.abs(H), 300, 900))  # monotone there: no peak
