"""The fine actuator u_f -> x_f measured in closed loop (Sec. 3.2, Fig. 4(a)) and its fit; the fine
loop's sensitivity by injection (Sec. 4.2, Fig. 8).

**Why closed loop.** The lens hangs on a 42 N/m suspension: with the actuators off it drifts with
the floor by ~+-130 nm (Fig. 5) and slowly with any force offset. So the fine loop (the DSA
controller's fine part, designed from the prior: :class:`~dsa_mj.identification.controllers.FineHold`)
holds it at the centre while a periodic multisine e is added at the plant input, u_f = C(-x_f) + e.
The plain H1 = S_uy/S_uu would then be biased towards -1/C wherever the loop gain is large (the
floor's x_f noise reaches u_f through C); the ratio of the cross spectra with the injected signal,
H = S_ex / S_eu, is not (:func:`~dsa_mj.measure.frf.periodic_frf`). The same record
gives the loop's input sensitivity u_f / e = S (the loop is SISO, so this is also its output
sensitivity); :func:`measure_sensitivity` measures S the way Fig. 8 is defined, with the multisine
added to the x_f the controller sees (y = x_f + d, S = S_dy / S_dd): two independent paths.

**Fit** (as the paper's Table 1, with m_f given, Sec. 3.1): k, c and K_af of (2), (4) in
H(s) = K_af / ((1 + s L/R)(m_f s^2 + c s + k)) behind the DAC's zero-order hold, sampled at the
ticks (:func:`~dsa_mj.measure.fit.zoh_response`). The coil lag L/R (Sec. 2's 71 uH and
4.8 ohm, the prior's tau_coil_s) and the hold are *in the model*, not fitted (a free lag would trade
against c in the phase); what the rig adds to them is fitted as a pure delay (``delay``: the
simulated rig's 2-substep integration lags the exact sampled-data model by ~3.5 us, 2.5 deg at
2 kHz; a lab rig adds its computation and I/O). The fit band stops at 2 kHz (the paper's "good fit
up to about 2 kHz"), below the ~6 kHz second mode that the model leaves out (it moves |H| by < 1 % at 2 kHz);
the calibration's fit (:data:`TWIN_FIT`) holds the mode and fits to 500 Hz.
Weighted by each line's standard error; standard errors of k, c, K_af from the fit's covariance.

**Amplitudes.** Below the 1 kHz crossover the loop cancels e (its output is -T e, T ~ 1) and the
lens moves by |P S| e: micrometres at 100-500 Hz, where k, c and K_af show, but ~1 nm near the 39 Hz
resonance, where |S| is -60 dB (those lines carry little weight; the fit says so in its errors).
Each line gets the same e, scaled so that the prior model's predicted peaks of the controller's
output, of u_f and of the lens motion stay inside ``FinePlan``'s bounds.

Units: m, V, s, N, Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsa_mj import design as D
from dsa_mj.design.params import NominalModel
from dsa_mj.identification.controllers import FineHold
from dsa_mj.identification.session import Session
from dsa_mj.measure.excitation import Lines, line_phasors, multisine, periodic_signal, random_phases, tiled
from dsa_mj.measure.fit import Estimate, FitResult, fit_frf, zoh_response
from dsa_mj.measure.frf import Frf, periodic_frf
from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import minimum_jerk

#: where the lens is held during the fine measurements: the middle of the travel, m
HOLD_X_C_M = 0.05
#: the paper's lines of Fig. 8 (measured sensitivity), Hz: 40 and 80 Hz are on a 5 Hz grid
SENSITIVITY_LINES_HZ = (5.0, 10.0, 20.0, 40.0, 60.0, 80.0, 120.0, 200.0, 300.0, 500.0, 700.0, 1000.0,
                        1500.0, 2000.0, 3000.0)


@dataclass(frozen=True)
class FinePlan:
    """The closed-loop fine FRF measurement.

    period: ticks per multisine period (4000: a 5 Hz grid); periods: analysed periods (one more,
    faded in, is discarded); band_hz, per_octave: the excited lines; line_V: e per line before
    scaling; u_peak_V, x_peak_m: bounds on the predicted peaks of the controller's output / u_f and
    of the lens motion; fit_band_hz: the lines fitted; second_mode: hold the prior's second mode
    (:class:`SecondMode`) in the fitted model instead of the rigid mover of (2); seed: the
    multisine's phases. The default is the paper's fit (Fig. 4(a): (2) up to 2 kHz);
    :data:`TWIN_FIT` is the calibration's.
    """

    period: int = 4000
    periods: int = 8
    band_hz: tuple[float, float] = (10.0, 2000.0)
    per_octave: float = 10.0
    line_V: float = 0.4
    u_peak_V: float = 4.0
    x_peak_m: float = 20e-6
    fit_band_hz: tuple[float, float] = (10.0, 2000.0)
    second_mode: bool = False
    seed: int = 1


#: The calibration's fine fit (dsa-mj calibrate, the twin): the prior's second mode held in the model
#: and the lines to 500 Hz, which fix k (the 39 Hz resonance), c and K_af (the mass line); above, the
#: response is the mode's, the coil lag's and the hold's, which the model holds and does not fit.
#: Measured (short plan, rigs default/A/B/C of tests/test_identification.py, seeds 11-12): k -0.1 to
#: -0.6 % (the paper's fit: -1.2 to -2.2 %), c -0.1 to +0.4 %, K_af -0.03 % (+0.12 %). With the
#: plant integrated at 10 substeps both fits with the mode read k within 0.2 %: what remains at the
#: default 2 substeps is the integration's error on the 6 kHz mode (models/dsa.xml: 0.06 dB / 2.5 deg
#: at 2 kHz).
TWIN_FIT = {"fit_band_hz": (10.0, 500.0), "second_mode": True}


@dataclass(frozen=True)
class FineResult:
    """u_f -> x_f at the lines (complex H, m/V, and its std error, from ``averages`` periods), the
    loop's S there (u_f / e), the fit (k, c, K_af with m_f and tau_coil_s as given) to the lines in
    ``fit_band_hz``."""

    f_hz: np.ndarray
    H: np.ndarray
    H_std: np.ndarray
    S: np.ndarray
    S_std: np.ndarray
    fit: FitResult
    m_f_kg: float
    tau_coil_s: float
    mode: SecondMode | None = None  #: the second mode held in the fitted model
    averages: int | None = None
    fit_band_hz: tuple[float, float] = FinePlan.fit_band_hz

    @property
    def fitted(self) -> np.ndarray:
        """The lines the fit used (a mask over f_hz)."""
        return (self.f_hz >= self.fit_band_hz[0]) & (self.f_hz <= self.fit_band_hz[1])

    @property
    def k(self) -> Estimate:
        return self.fit.estimate("k", "N/m")

    @property
    def c(self) -> Estimate:
        return self.fit.estimate("c", "N s/m")

    @property
    def K_af(self) -> Estimate:
        return self.fit.estimate("K_af", "N/V")

    def model(self, f_hz: np.ndarray, fs: float) -> np.ndarray:
        """The fitted sampled-data response at f_hz (m/V)."""
        v = self.fit.values
        return fine_model(v["k"], v["c"], v["K_af"], self.m_f_kg, self.tau_coil_s, f_hz, fs, v["delay"],
                          self.mode)


@dataclass(frozen=True)
class SecondMode:
    """The fine mover's second mode (Sec. 3.2, ~6 kHz), held in the fitted model as the prior has
    it: a part m_kg of m_f on a spring k_N_per_m with damper c_N_s_per_m (models/dsa.xml's
    appendage). Above the fitted band, so not fitted (:data:`TWIN_FIT` holds it)."""

    m_kg: float
    k_N_per_m: float
    c_N_s_per_m: float

    @classmethod
    def of(cls, prior: RigParams) -> SecondMode:
        f = prior.fine
        return cls(f.m_appendage_kg, f.k_flex_N_per_m, f.c_flex_N_s_per_m)


def fine_model(k: float, c: float, K_af: float, m_f: float, tau: float, f_hz: np.ndarray, fs: float,
               delay_s: float = 0.0, mode: SecondMode | None = None) -> np.ndarray:
    """K_af e^{-s delay} / ((1 + s tau)(m_f s^2 + c s + k)) behind the zero-order hold, u[n] -> x_f[n]
    (m/V), (2) with the coil lag; delay_s: what the rig adds to the hold (computation, I/O, the
    integrator's lag). mode: the second mode held in the model (the lens m_f - m, the part m on its
    spring; x_f is the lens), None for the rigid mover of (2)."""
    if mode is None:
        # states: lens deflection x (m), its velocity (m/s), the coil force F (N): tau F' = K_af u - F
        A = [[0.0, 1.0, 0.0], [-k / m_f, -c / m_f, 1.0 / m_f], [0.0, 0.0, -1.0 / tau]]
        H = zoh_response(A, [0.0, 0.0, K_af / tau], [1.0, 0.0, 0.0], f_hz, fs)
    else:
        m_l, m_a, k2, c2 = m_f - mode.m_kg, mode.m_kg, mode.k_N_per_m, mode.c_N_s_per_m
        # states: lens x, x', the part's x_a, x_a' (m, m/s), the coil force F (N) on the lens
        A = [[0.0, 1.0, 0.0, 0.0, 0.0],
             [-(k + k2) / m_l, -(c + c2) / m_l, k2 / m_l, c2 / m_l, 1.0 / m_l],
             [0.0, 0.0, 0.0, 1.0, 0.0],
             [k2 / m_a, c2 / m_a, -k2 / m_a, -c2 / m_a, 0.0],
             [0.0, 0.0, 0.0, 0.0, -1.0 / tau]]
        H = zoh_response(A, [0.0, 0.0, 0.0, 0.0, K_af / tau], [1.0, 0.0, 0.0, 0.0, 0.0], f_hz, fs)
    return H * np.exp(-2j * np.pi * np.asarray(f_hz) * delay_s) if delay_s else H


def _prior_loop(prior: RigParams, f_hz: np.ndarray) -> tuple[D.Design, np.ndarray, np.ndarray]:
    """The prior's design, its fine plant and its implemented-loop sensitivity at f_hz."""
    design = D.make_design(params=prior)
    m = NominalModel.from_rig(prior)
    P = fine_model(m.k, m.c, m.K_af, m.m_f, prior.fine.tau_coil_s, f_hz, prior.fs_hz)
    S = D.freq_response(D.implemented_fine_sensitivity(design.model, design.pid, design.kalman,
                                                       design.decoupling.lpf_hz, design.ts), f_hz)
    return design, P, S


def _peak(lines: Lines, phasors: np.ndarray) -> float:
    return float(np.abs(periodic_signal(lines, phasors)).max())


def excitation(prior: RigParams, plan: FinePlan) -> tuple[np.ndarray, Lines]:
    """One period of e (V) and its lines, scaled to the plan's bounds on the prior."""
    lines = Lines.band(prior.fs_hz, plan.period, *plan.band_hz, plan.per_octave)
    _, P, S = _prior_loop(prior, lines.f_hz)
    e1 = multisine(lines, plan.line_V, random_phases(lines.count, plan.seed), crest_iterations=30)
    E = line_phasors(e1, lines)
    peaks = {"controller": _peak(lines, E * (1 - S)), "u_f": _peak(lines, E * S),
             "x_f": _peak(lines, E * S * P)}
    scale = min(1.0, plan.u_peak_V / peaks["controller"], plan.u_peak_V / peaks["u_f"],
                plan.x_peak_m / peaks["x_f"])
    return e1 * scale, lines


def measure_fine(session: Session, plan: FinePlan | None = None) -> tuple[Frf, np.ndarray, np.ndarray]:
    """The closed-loop injection: (u_f -> x_f at the lines, S = u_f / e there, its std error)."""
    plan = plan or FinePlan()
    prior, fs = session.prior, session.fs
    e1, lines = excitation(prior, plan)
    e = tiled(e1, plan.periods + 1)
    duration = e.size / fs
    design = D.make_design(params=prior)
    rec = session.move("fine FRF (closed loop)", FineHold(design, e_f=e),
                       minimum_jerk(distance_m=0.0, duration_s=duration, start_m=HOLD_X_C_M), duration)
    S = periodic_frf(rec["e_f"], rec["u_f"], lines)
    return periodic_frf(rec["u_f"], rec["x_f"], lines), S.H, S.H_std


def fit_fine(prior: RigParams, frf: Frf, S: np.ndarray, S_std: np.ndarray, m_f_kg: float | None = None,
             fit_band_hz: tuple[float, float] = FinePlan.fit_band_hz,
             second_mode: bool = False) -> FineResult:
    """k, c, K_af (and the rig's extra delay) fitted to the measured u_f -> x_f, m_f given;
    second_mode: with the prior's second mode held in the model (:class:`SecondMode`)."""
    fs = prior.fs_hz
    m_f = prior.fine.m_f_kg if m_f_kg is None else m_f_kg
    tau = prior.fine.tau_coil_s
    mode = SecondMode.of(prior) if second_mode else None
    f, H, H_std = frf.f_hz, frf.H, frf.H_std
    band = (f >= fit_band_hz[0]) & (f <= fit_band_hz[1])
    m0 = NominalModel.from_rig(prior)

    def model(p: dict[str, float], ff: np.ndarray) -> np.ndarray:
        return fine_model(p["k"], p["c"], p["K_af"], m_f, tau, ff, fs, p["delay"], mode)

    fit = fit_frf(model, {"k": m0.k, "c": m0.c, "K_af": m0.K_af, "delay": 0.0}, f[band], H[band],
                  H_std[band], positive=("k", "c", "K_af"), scales={"delay": 1e-6})
    return FineResult(f_hz=f, H=H, H_std=H_std, S=S, S_std=S_std, fit=fit, m_f_kg=m_f, tau_coil_s=tau,
                      mode=mode, averages=frf.averages, fit_band_hz=tuple(fit_band_hz))


def identify_fine(session: Session, plan: FinePlan | None = None, m_f_kg: float | None = None) -> FineResult:
    """Measure u_f -> x_f in closed loop on the session's rig and fit k, c, K_af (m_f given).

    m_f_kg: the fine moving mass the user supplies (default the prior's, Sec. 3.1: 0.7 g).
    """
    plan = plan or FinePlan()
    frf, S, S_std = measure_fine(session, plan)
    return fit_fine(session.prior, frf, S, S_std, m_f_kg, plan.fit_band_hz, plan.second_mode)


@dataclass(frozen=True)
class SensitivityResult:
    """The fine loop's S = y / d at the lines (output injection, Fig. 8), its std error, and the
    noise floor (|S| a line would show with no excitation): lines below ~10x it are unreliable."""

    f_hz: np.ndarray
    S: np.ndarray
    S_std: np.ndarray

    def db_at(self, f_hz: float) -> float:
        """20 log10 |S| at the line nearest f_hz."""
        return float(20 * np.log10(np.abs(self.S[int(np.argmin(np.abs(self.f_hz - f_hz)))])))


def measure_sensitivity(session: Session, periods: int = 6, period: int = 4000,
                        line_x_m: float = 5e-6, line_u_V: float = 0.2, seed: int = 2) -> SensitivityResult:
    """S of the fine loop (the DSA controller's fine part, prior design) with a multisine d added to
    the measured x_f: y = x_f + d, S = S_dy / S_dd. Line amplitudes: at most ``line_x_m`` of lens
    motion and ``line_u_V`` of u_f each, on the prior's model (as experiments/fine_loop.py)."""
    prior, fs = session.prior, session.fs
    lines = Lines.nearest(fs, period, SENSITIVITY_LINES_HZ)
    design, P, S0 = _prior_loop(prior, lines.f_hz)
    T = 1 - S0
    CS = -np.where(np.abs(P) > 0, T / P, 0.0)  # d -> u_f is -C S = -T / P
    amp = np.minimum(line_x_m / np.abs(T), line_u_V / np.abs(CS))
    d = tiled(multisine(lines, amp, random_phases(lines.count, seed), crest_iterations=30), periods + 1)
    duration = d.size / fs
    rec = session.move("fine-loop sensitivity (output injection)", FineHold(design, d_f=d),
                       minimum_jerk(distance_m=0.0, duration_s=duration, start_m=HOLD_X_C_M), duration)
    S = periodic_frf(rec["d_f"], rec["x_f"] + rec["d_f"], lines)
    return SensitivityResult(f_hz=S.f_hz, S=S.H, S_std=S.H_std)
