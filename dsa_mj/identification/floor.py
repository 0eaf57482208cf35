"""Both actuators at 0 V (Sec. 3.3, Fig. 5): what the floor does to x_f and x_c, and the
interferometers' noise.

The heads sit on the frame, so with the actuators off x_f is the lens's motion relative to the
frame: the floor x_g moves the frame, the frame the carriage (held by its bearings' elastic
pre-rolling contact, ~50 Hz), the carriage the lens (39 Hz suspension). x_f with the actuators off
is therefore the floor seen through these resonances, not the floor itself: most of the floor's
motion (2-20 Hz) moves everything together and x_f hardly sees it. What is measured here:

* the statistics of the record itself (x_f rms, half range, power below 80 Hz: Fig. 5's numbers);
* the floor model of the twin (models/dsa.xml: white noise through a resonant low-pass at mode_hz
  with damping zeta and a 2nd-order high-pass at highpass_hz, scaled to rms_m): rms_m, mode_hz and
  zeta are fitted to the Welch PSDs of x_f and x_c together, through the transmissibility of the
  identified chain (k, c with m_f given; the contact k_ps, c_ps; the frame); the high-pass corner
  is held at the prior (a record of seconds cannot see below ~2 Hz through a 39 Hz suspension);
* the interferometer noise: above ~2 kHz both spectra are flat, the heads' white noise plus their
  1.25 nm quantisation (res^2 / 12): sigma^2 = P_hf fs / 2 - res^2 / 12, from each head.

Units: m, s, Hz, N, kg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

from dsa_mj.identification.controllers import Idle
from dsa_mj.identification.session import Session
from dsa_mj.measure import spectra, timedomain
from dsa_mj.measure.fit import Estimate
from dsa_mj.params import FloorParams
from dsa_mj.sim.disturbance import floor_filter
from dsa_mj.trajectory.moves import minimum_jerk

TWO_PI = 2 * math.pi
#: the transient of the lens released at rest into a floor already moving: skipped, s
SETTLE_S = 0.25
#: Welch segment (ticks): 0.82 s, 1.2 Hz resolution
NPERSEG = 16384
#: the fitted band of the PSDs, Hz, and the band read as the heads' white noise
FIT_BAND_HZ = (3.0, 300.0)
NOISE_BAND_HZ = (2000.0, 9000.0)


@dataclass(frozen=True)
class Chain:
    """The lumped chain from the floor to the heads (SI): lens m_f on k, c; carriage body m_cb on
    the contact k_ps, c_ps; frame M (with the rolling elements) on k_fr, c_fr to the floor."""

    m_f: float
    k: float
    c: float
    m_cb: float
    k_ps: float
    c_ps: float
    M: float
    k_fr: float
    c_fr: float

    def transmissibility(self, f_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_f / x_g, x_c / x_g) at f_hz: the heads' readings per metre of floor displacement.

        The floor drives the frame through its support, F = k_fr x_g + c_fr x_g' (dsa_mj/sim/plant.py)."""
        s = 1j * TWO_PI * np.asarray(f_hz, dtype=float)
        z_l = self.c * s + self.k
        z_p = self.c_ps * s + self.k_ps
        # absolute motions: lens on carriage body, body on frame, frame on floor (impedances)
        lens_per_body = z_l / (self.m_f * s * s + z_l)
        body_load = self.m_f * s * s * lens_per_body  # the lens's force back on the body per body motion
        body_per_frame = z_p / (self.m_cb * s * s + z_p + body_load)
        frame_load = (self.m_cb * s * s + body_load) * body_per_frame
        z_fr = self.c_fr * s + self.k_fr
        frame_per_floor = z_fr / (self.M * s * s + z_fr + frame_load)
        x_f = (lens_per_body * body_per_frame - 1.0) * frame_per_floor
        x_c = (body_per_frame - 1.0) * frame_per_floor
        return x_f, x_c


def floor_psd(p: FloorParams, f_hz: np.ndarray, fs: float) -> np.ndarray:
    """One-sided PSD (m^2/Hz) of the twin's floor displacement x_g (dsa_mj.sim.disturbance)."""
    b, a = floor_filter(p, fs)
    grid = np.geomspace(1e-3, fs / 2, 20000)
    _, h = signal.freqz(b, a, worN=grid, fs=fs)
    gain2 = 2.0 / fs * np.trapezoid(np.abs(h) ** 2, grid)
    _, hf = signal.freqz(b, a, worN=np.asarray(f_hz, dtype=float), fs=fs)
    return (p.rms_m**2 / gain2) * np.abs(hf) ** 2 * 2.0 / fs if gain2 > 0 else np.zeros(len(f_hz))


def heads_psd(chain: Chain, p: FloorParams, f_hz: np.ndarray, fs: float, noise_f: float,
              noise_c: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's one-sided PSDs (m^2/Hz) of x_f and x_c at rest: the floor ``p`` through ``chain``
    plus each head's white noise level (noise_f, noise_c, m^2/Hz)."""
    Tf, Tc = chain.transmissibility(f_hz)
    Pg = floor_psd(p, f_hz, fs)
    return np.abs(Tf) ** 2 * Pg + noise_f, np.abs(Tc) ** 2 * Pg + noise_c


@dataclass(frozen=True)
class FloorResult:
    """The record's statistics, the fitted floor model, the heads' noise; the Welch PSDs (f_hz,
    psd_f, psd_c, from ``segments`` segments) and the heads' white levels in them (m^2/Hz)."""

    record_s: float
    x_f_rms_m: float
    x_f_half_range_m: float
    x_f_power_below_80hz: float
    rms: Estimate
    mode_hz: Estimate
    zeta: Estimate
    highpass_hz: float
    noise_std: Estimate
    noise_std_f_m: float
    noise_std_c_m: float
    f_hz: np.ndarray
    psd_f: np.ndarray
    psd_c: np.ndarray
    fit_chi2_red: float
    segments: int
    noise_psd_f: float
    noise_psd_c: float

    def floor_params(self) -> FloorParams:
        """The fitted floor model."""
        return FloorParams(mode_hz=self.mode_hz.value, zeta=self.zeta.value, highpass_hz=self.highpass_hz,
                           rms_m=self.rms.value)


def noise_std_from_level(x: np.ndarray, level: float, fs: float, resolution_m: float, nperseg: int,
                         seed: int = 0) -> float:
    """The head's Gaussian noise sigma (m) that, added to the measured motion and quantised to
    ``resolution_m``, gives the measured high-frequency PSD level (m^2/Hz) in NOISE_BAND_HZ.

    Not sigma^2 = level fs / 2 - res^2 / 12: a slow motion crossing the 1.25 nm steps every few
    samples makes the quantisation error coloured, with less than its share res^2/12 above 2 kHz;
    so the measured motion (x low-passed at 1 kHz) is quantised with trial sigmas (seeded) and the
    level interpolated.
    """
    b, a = signal.butter(4, 1000.0, fs=fs)
    smooth = signal.filtfilt(b, a, x)
    rng = np.random.default_rng(seed)
    white = rng.standard_normal(x.size)
    trial = np.array([0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.5, 2.0, 3.0]) * resolution_m
    levels = []
    for sd in trial:
        y = np.rint((smooth + sd * white) / resolution_m) * resolution_m
        f, P = spectra.psd(y - y.mean(), fs, nperseg=nperseg)
        hf = (f >= NOISE_BAND_HZ[0]) & (f <= NOISE_BAND_HZ[1])
        levels.append(float(np.median(P[hf])))
    levels = np.maximum.accumulate(np.array(levels))
    if level <= levels[0]:
        return 0.0
    if level >= levels[-1]:
        return float(math.sqrt(max(0.0, level * fs / 2 - resolution_m**2 / 12)))
    return float(np.interp(level, levels, trial))


def record_at_rest(session: Session, duration_s: float, x_c0: float | None = None):
    """Both actuators at 0 V for duration_s at x_c0 (default mid-travel); the move's record."""
    lo, hi = session.envelope.travel_m
    x0 = 0.5 * (lo + hi) if x_c0 is None else x_c0
    return session.move("actuators off (floor)", Idle(),
                        minimum_jerk(distance_m=0.0, duration_s=duration_s, start_m=x0), duration_s)


def analyse_floor(x_f: np.ndarray, x_c: np.ndarray, fs: float, chain: Chain, prior: FloorParams,
                  resolution_m: float) -> FloorResult:
    """Fit the floor model to the 0 V records x_f, x_c (m, per tick) through ``chain``."""
    skip = round(SETTLE_S * fs)
    xf, xc = x_f[skip:] - np.mean(x_f[skip:]), x_c[skip:] - np.mean(x_c[skip:])
    nper = min(NPERSEG, xf.size)
    f, Pf = spectra.psd(xf, fs, nperseg=nper)
    _, Pc = spectra.psd(xc, fs, nperseg=nper)
    segments = max(1, 2 * xf.size // nper - 1)  # Welch, 50 % overlap
    hf = (f >= NOISE_BAND_HZ[0]) & (f <= NOISE_BAND_HZ[1])
    N_f, N_c = float(np.median(Pf[hf])), float(np.median(Pc[hf]))
    sig = [noise_std_from_level(x, N, fs, resolution_m, nper) for x, N in ((xf, N_f), (xc, N_c))]
    sigma = 0.5 * (sig[0] + sig[1])
    sigma_std = abs(sig[0] - sig[1]) / 2 + 0.02 * sigma  # the two heads' spread, and the method's 2 %

    band = (f >= FIT_BAND_HZ[0]) & (f <= FIT_BAND_HZ[1])
    fb = f[band]
    yf, yc = np.log(Pf[band]), np.log(Pc[band])

    def model(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = FloorParams(mode_hz=math.exp(z[1]), zeta=math.exp(z[2]), highpass_hz=prior.highpass_hz,
                        rms_m=math.exp(z[0]))
        return tuple(np.log(P) for P in heads_psd(chain, p, fb, fs, N_f, N_c))

    def residual(z: np.ndarray) -> np.ndarray:
        mf, mc = model(z)
        return np.concatenate((yf - mf, yc - mc))

    z0 = np.log([prior.rms_m, prior.mode_hz, prior.zeta])
    sol = least_squares(residual, z0, method="lm", diff_step=1e-4)  # the floor filter is noisy at 1e-8
    # each log-PSD bin has std ~ 1/sqrt(K) (chi-square with 2K dof); the covariance from the
    # Jacobian, scaled by the reduced chi-square when that is larger (model error)
    dof = max(1, sol.fun.size - 3)
    chi2 = float(np.sum(sol.fun**2) * segments / dof)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) / segments * max(1.0, chi2)
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.full(3, np.inf)
    rms, mode, zeta = np.exp(sol.x)
    return FloorResult(
        record_s=xf.size / fs, x_f_rms_m=float(np.std(xf)),
        x_f_half_range_m=0.5 * timedomain.peak_to_peak(xf),
        x_f_power_below_80hz=spectra.power_fraction_below(xf, fs, 80.0, nperseg=nper),
        rms=Estimate(float(rms), float(rms * sd[0]), "m"),
        mode_hz=Estimate(float(mode), float(mode * sd[1]), "Hz"),
        zeta=Estimate(float(zeta), float(zeta * sd[2]), "-"), highpass_hz=prior.highpass_hz,
        noise_std=Estimate(sigma, sigma_std, "m"), noise_std_f_m=sig[0], noise_std_c_m=sig[1],
        f_hz=f, psd_f=Pf, psd_c=Pc, fit_chi2_red=chi2, segments=segments, noise_psd_f=N_f, noise_psd_c=N_c)
