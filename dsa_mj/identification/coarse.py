"""The coarse actuator u_c -> x_c (Sec. 3.2, Fig. 4(d)): sliding, for K_ac and the frame mode; at
rest, for the bearings' elastic pre-rolling contact; one joint fit of both.

**Sliding.** At rest the carriage sits on the bearings' elastic pre-rolling contact (a ~50 Hz
spring-mass in the simulated rig): u_c -> x_c would measure that spring, not the mass line of (7).
So a PID on the evaluation interferometer (:class:`~dsa_mj.identification.controllers.CarriageTracker`,
~10 Hz, prior m_c and K_ac) drives the carriage at a slow constant velocity along the rail while a
periodic multisine is added to u_c. The low lines share a velocity-ripple budget (the prior's
predicted peak ripple at most half the cruise speed: the velocity never reverses, friction stays a
constant force in the direction of motion, the Coulomb level, not a nonlinearity), the high ones
a peak-force budget. Slow, because the friction's variation along the rail is the noise: its
spectrum above the rate at which the carriage crosses it grows as v^3. The indirect estimate
H = S_ex / S_eu (dsa_mj.measure.frf.periodic_frf) removes the loop; x_c less the (exactly known)
ramp is detrended per period.

**At rest.** The same multisine idea with the carriage held by its bearings (no feedback), the peak
force a third of the prior's smallest breakaway friction: the contact never slips.

**Model** (relative coordinates, as the heads sit on the frame; behind the DAC's hold; the twin's
structure, models/dsa.xml): the motor force F_c = K_ac u_c (1) acts between the carriage and the
frame; the carriage body m_c - m_b rides on the rolling elements m_b through the contact
Z_ps = c_ps s + k_ps; the rolling elements slide on the frame with a constant (Coulomb) force, or
stick to it at rest; the frame Z_fr = M s^2 + c s + k carries the heads and the motor stator.

    sliding:  x_c / F_c = 1 / Z_car + 1 / Z_fr,
              Z_car = (m_c - m_b) s^2 + m_b s^2 Z_ps / (m_b s^2 + Z_ps)
    at rest:  x_c / F_c = 1 / (Z_ps + (m_c - m_b) s^2 Z_frb / (Z_frb + (m_c - m_b) s^2)),
              Z_frb = Z_fr + m_b s^2

While sliding, below the contact's corner this is the mass line 1/(m_c s^2) of (7) plus the frame
mode the paper saw at ~240 Hz (a pole at w = sqrt(k/M), an antiresonance below it). With m_c given
(the paper's 8.5 kg, Sec. 3.1: only K_ac/m_c shows in u_c -> x_c) and m_b the prior's, one joint
least-squares fit of both FRFs gives K_ac, the frame's frequency w, damping zeta and modal mass M,
k_ps, c_ps and a delay (what the rig adds to the hold: the simulated rig's semi-implicit Euler
substeps move x_c ahead by up to half a substep).

Units: m, V, s, N, Hz, kg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dsa_mj.identification.controllers import CarriageTracker
from dsa_mj.identification.session import Session
from dsa_mj.measure.excitation import Lines, line_phasors, multisine, periodic_signal, random_phases, tiled
from dsa_mj.measure.fit import Estimate, FitResult, fit_frf, zoh_response
from dsa_mj.measure.frf import Frf, periodic_frf
from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import linear_acceleration, minimum_jerk

TWO_PI = 2 * math.pi


def _chain(masses: list[float], links: list[tuple[int, int, float, float]], force: tuple[int, int],
           out: tuple[int, int], K_ac: float, f_hz: np.ndarray, fs: float, delay_s: float) -> np.ndarray:
    """u[n] -> (x_out[0] - x_out[1])[n] of lumped masses (kg) joined by springs-dampers (i, j, k, c)
    (j = -1: the ground), the motor force K_ac u between bodies force[0] (+) and force[1] (-)."""
    n = len(masses)
    K, Cm = np.zeros((n, n)), np.zeros((n, n))
    for i, j, k, c in links:
        for (a, b), sgn in (((i, i), 1.0), ((j, j), 1.0), ((i, j), -1.0), ((j, i), -1.0)):
            if a >= 0 and b >= 0:
                K[a, b] += sgn * k
                Cm[a, b] += sgn * c
    Minv = np.diag(1.0 / np.asarray(masses))
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ Cm]])
    B = np.zeros(2 * n)
    B[n + force[0]] += K_ac / masses[force[0]]
    B[n + force[1]] -= K_ac / masses[force[1]]
    C = np.zeros(2 * n)
    C[out[0]], C[out[1]] = 1.0, -1.0
    H = zoh_response(A, B, C, f_hz, fs)
    return H * np.exp(-TWO_PI * 1j * np.asarray(f_hz) * delay_s)


def _frame_kc(M: float, mode_hz: float, zeta: float) -> tuple[float, float]:
    w = TWO_PI * mode_hz
    return M * w * w, 2 * zeta * M * w


def sliding_model(f_hz: np.ndarray, fs: float, K_ac: float, m_c: float, m_b: float, M: float, mode_hz: float,
                  zeta: float, k_ps: float, c_ps: float, delay_s: float = 0.0) -> np.ndarray:
    """u[n] -> x_c[n] while sliding (m/V), the model above. Bodies: frame, carriage body, rolling
    elements (free on the frame: the Coulomb force is constant)."""
    k_fr, c_fr = _frame_kc(M, mode_hz, zeta)
    return _chain([M, m_c - m_b, m_b], [(0, -1, k_fr, c_fr), (1, 2, k_ps, c_ps)], (1, 0), (1, 0),
                  K_ac, f_hz, fs, delay_s)


def rest_model(f_hz: np.ndarray, fs: float, K_ac: float, m_c: float, m_b: float, M: float, mode_hz: float,
               zeta: float, k_ps: float, c_ps: float, delay_s: float = 0.0) -> np.ndarray:
    """u[n] -> x_c[n] with the carriage at rest on its contact (m/V), the model above. Bodies: frame
    with the rolling elements stuck to it, carriage body."""
    k_fr, c_fr = _frame_kc(M, mode_hz, zeta)
    return _chain([M + m_b, m_c - m_b], [(0, -1, k_fr, c_fr), (1, 0, k_ps, c_ps)], (1, 0), (1, 0),
                  K_ac, f_hz, fs, delay_s)


@dataclass(frozen=True)
class CoarsePlan:
    """The u_c -> x_c measurements (sliding, and at rest).

    period: ticks per multisine period (8000: a 2.5 Hz grid, half the frame mode's ~5 Hz bandwidth);
    periods: analysed periods (one more is faded in); speed_m_per_s: the cruise speed; v_line_m_per_s:
    the starting velocity amplitude per line, lowered until the prior's predicted peak velocity
    ripple is at most ripple_fraction of the cruise speed (and, in the dense band, each line's
    resonant ringing of the frame at most frame_ripple_fraction of it); F_line_min_N, F_line_max_N:
    each line's force, the upper bound lowered until the multisine's peak force is at most F_peak_N; band_hz,
    per_octave: log lines; dense_hz, dense_step: every dense_step-th grid line in this band too (the
    frame mode); bandwidth_hz: the tracking PID's; rest_periods, rest_period, rest_force_fraction,
    rest_band_hz: the measurement at rest (peak force = rest_force_fraction x the prior's smallest
    breakaway friction).
    """

    period: int = 8000
    periods: int = 6
    speed_m_per_s: float = 0.005
    v_line_m_per_s: float = 1.0e-3
    F_line_min_N: float = 1.0
    F_line_max_N: float = 10.0
    ripple_fraction: float = 0.5
    frame_ripple_fraction: float = 0.3
    F_peak_N: float = 60.0
    band_hz: tuple[float, float] = (15.0, 800.0)
    per_octave: float = 8.0
    dense_hz: tuple[float, float] = (170.0, 330.0)
    dense_step: int = 2
    bandwidth_hz: float = 10.0
    t_acc_s: float = 0.1
    rest_periods: int = 4
    rest_period: int = 4000
    rest_force_fraction: float = 0.3
    rest_band_hz: tuple[float, float] = (5.0, 400.0)
    seed: int = 3


@dataclass(frozen=True)
class CoarseResult:
    """The two FRFs (``rest`` None if it was not measured: k_ps, c_ps then stay at the prior) and the
    joint fit (K_ac, M, mode_hz, zeta, k_ps, c_ps, delay) with m_c, m_b as given, to the sliding
    lines in ``fit_band_hz`` and every line at rest."""

    sliding: Frf
    rest: Frf | None
    fit: FitResult
    m_c_kg: float
    m_b_kg: float
    fixed: dict[str, float]
    fit_band_hz: tuple[float, float] = (15.0, 800.0)

    def estimate(self, name: str, unit: str) -> Estimate | None:
        """A fitted parameter, or None if it was held (``fixed``)."""
        return None if name in self.fixed else self.fit.estimate(name, unit)

    @property
    def K_ac(self) -> Estimate:
        return self.fit.estimate("K_ac", "N/V")

    @property
    def mode_hz(self) -> Estimate:
        return self.fit.estimate("mode_hz", "Hz")

    @property
    def zeta(self) -> Estimate:
        return self.fit.estimate("zeta", "-")

    @property
    def frame_mass(self) -> Estimate:
        return self.fit.estimate("M", "kg")

    def value(self, name: str) -> float:
        return self.fixed.get(name, self.fit.values.get(name, math.nan))

    @property
    def fitted(self) -> np.ndarray:
        """The sliding lines the fit used (a mask over sliding.f_hz)."""
        f = self.sliding.f_hz
        return (f >= self.fit_band_hz[0]) & (f <= self.fit_band_hz[1])

    def sliding_model(self, f_hz: np.ndarray, fs: float) -> np.ndarray:
        """The fitted u_c -> x_c while sliding at f_hz (m/V)."""
        return sliding_model(f_hz, fs, *self._model_args())

    def rest_model(self, f_hz: np.ndarray, fs: float) -> np.ndarray:
        """The fitted u_c -> x_c at rest at f_hz (m/V)."""
        return rest_model(f_hz, fs, *self._model_args())

    def _model_args(self) -> tuple[float, ...]:
        v = self.value
        return (v("K_ac"), self.m_c_kg, self.m_b_kg, v("M"), v("mode_hz"), v("zeta"), v("k_ps"), v("c_ps"),
                v("delay"))


def _lines(fs: float, plan: CoarsePlan) -> Lines:
    n = plan.period
    log = Lines.band(fs, n, *plan.band_hz, plan.per_octave)
    k0, k1 = math.ceil(plan.dense_hz[0] * n / fs), math.floor(plan.dense_hz[1] * n / fs)
    return Lines(fs, n, np.unique(np.concatenate((log.k, np.arange(k0, k1 + 1, plan.dense_step)))))


def _sliding_excitation(prior: RigParams, plan: CoarsePlan, m_c: float, lines: Lines) -> np.ndarray:
    """One period of e_c (V): the low lines share the ripple budget, the high ones the peak force.

    The relative velocity the friction sees is the carriage's ripple plus the frame's ringing: at
    the frame's resonance one line of force F moves the heads at ~F / c_frame, so each line of the
    band where the mode may sit is held to ``frame_ripple_fraction`` x cruise speed x the prior's
    frame damping (a reversal there would add Coulomb damping to the very mode being measured).
    """
    K0 = prior.coarse.K_ac_N_per_V
    f = lines.f_hz
    s = 1j * TWO_PI * f
    wb = TWO_PI * plan.bandwidth_hz
    L = (wb * wb + 1.4 * wb * s + wb**3 / 5 / s) / (s * s)  # PID (controllers.CarriageTracker) / (m_c s^2)
    to_v = 1.0 / (m_c * s) / (1 + L)  # force -> velocity on the prior's mass line, loop closed
    budget = plan.ripple_fraction * plan.speed_m_per_s
    in_mode_band = (f >= plan.dense_hz[0]) & (f <= plan.dense_hz[1])
    F_mode = plan.frame_ripple_fraction * plan.speed_m_per_s * prior.frame.c_N_s_per_m
    v_line, F_max = plan.v_line_m_per_s, plan.F_line_max_N
    for _ in range(12):
        F = np.clip(m_c * TWO_PI * f * v_line, min(plan.F_line_min_N, F_max), F_max)
        F = np.where(in_mode_band, np.minimum(F, F_mode), F)
        e1 = multisine(lines, F / K0, random_phases(lines.count, plan.seed), crest_iterations=30)
        ripple = float(np.abs(periodic_signal(lines, line_phasors(e1, lines) * K0 * to_v)).max())
        peak = float(np.abs(e1).max() * K0)
        if ripple <= budget * 1.001 and peak <= plan.F_peak_N * 1.001:
            break
        v_line *= min(1.0, budget / ripple)
        F_max *= min(1.0, plan.F_peak_N / peak)
    return e1 * min(1.0, budget / ripple, plan.F_peak_N / peak)


def measure_sliding(session: Session, plan: CoarsePlan, m_c: float) -> Frf:
    """u_c -> x_c on a carriage sliding at plan.speed_m_per_s, centred in the travel."""
    prior, fs = session.prior, session.fs
    lines = _lines(fs, plan)
    e_cruise = tiled(_sliding_excitation(prior, plan, m_c, lines), plan.periods + 1)
    settle_s = 3.0 / plan.bandwidth_hz  # the tracking loop settles on the cruise before e starts
    t0 = 0.02
    lead = round((t0 + plan.t_acc_s + settle_s) * fs)
    cruise_s = settle_s + e_cruise.size / fs
    duration_move = 2 * plan.t_acc_s + cruise_s
    distance = plan.speed_m_per_s * (duration_move - plan.t_acc_s)
    lo, hi = session.envelope.travel_m
    start = lo + 0.5 * (hi - lo - distance)
    if start < lo:
        raise ValueError(f"coarse FRF: the cruise needs {distance * 1e3:.0f} mm, more than the travel; "
                         "lower the speed or the periods")
    traj = linear_acceleration(distance, plan.t_acc_s, cruise_s, t0_s=t0, start_m=start)
    e = np.zeros(round((t0 + duration_move + 0.05) * fs))
    e[lead:lead + e_cruise.size] = e_cruise
    ctrl = CarriageTracker(m_c, prior.coarse.K_ac_N_per_V, fs, plan.bandwidth_hz, e_c=e)
    rec = session.move("coarse FRF (sliding)", ctrl, traj, e.size / fs)
    sl = slice(lead, lead + e_cruise.size + 1)
    # x_c less the reference (a ramp during the cruise, known exactly), detrended per period
    return periodic_frf(rec["u_c"][sl], (rec["x_c"] - rec["r"])[sl], lines, detrend=True)


def measure_rest(session: Session, plan: CoarsePlan, x_c0: float | None = None) -> Frf:
    """u_c -> x_c with the carriage held by its bearings (no feedback), at x_c0 (default mid-travel)."""
    prior, fs = session.prior, session.fs
    lo, hi = session.envelope.travel_m
    x0 = 0.5 * (lo + hi) if x_c0 is None else x_c0
    lines = Lines.band(fs, plan.rest_period, *plan.rest_band_hz, 10.0)
    e1 = multisine(lines, 1.0, random_phases(lines.count, plan.seed + 1), crest_iterations=30)
    e1 *= plan.rest_force_fraction * prior.friction.min_N / prior.coarse.K_ac_N_per_V / np.abs(e1).max()
    e = tiled(e1, plan.rest_periods + 1)
    duration = e.size / fs
    ctrl = CarriageTracker(prior.coarse.m_c_kg, prior.coarse.K_ac_N_per_V, fs, bandwidth_hz=0.0, e_c=e)
    rec = session.move("coarse FRF (at rest, pre-rolling contact)", ctrl,
                       minimum_jerk(distance_m=0.0, duration_s=duration, start_m=x0), duration)
    return periodic_frf(rec["u_c"], rec["x_c"], lines)


def fit_coarse(prior: RigParams, sliding: Frf, rest: Frf | None, m_c_kg: float | None = None,
               fit_band_hz: tuple[float, float] = (15.0, 800.0)) -> CoarseResult:
    """The joint fit of the model above to the sliding FRF and (if given) the one at rest."""
    fs = prior.fs_hz
    m_c = prior.coarse.m_c_kg if m_c_kg is None else m_c_kg
    m_b = prior.coarse.m_bristle_kg
    band = (sliding.f_hz >= fit_band_hz[0]) & (sliding.f_hz <= fit_band_hz[1])
    fs_, Hs, ss = sliding.f_hz[band], sliding.H[band], sliding.H_std[band]
    n_s = fs_.size
    fixed = {} if rest is not None else {"k_ps": prior.coarse.k_presliding_N_per_m,
                                         "c_ps": prior.coarse.c_presliding_N_s_per_m}
    f_all = fs_ if rest is None else np.concatenate((fs_, rest.f_hz))
    H_all = Hs if rest is None else np.concatenate((Hs, rest.H))
    s_all = ss if rest is None else np.concatenate((ss, rest.H_std))

    def model(p: dict[str, float], ff: np.ndarray) -> np.ndarray:
        q = {**p, **fixed}
        args = (q["K_ac"], m_c, m_b, q["M"], q["mode_hz"], q["zeta"], q["k_ps"], q["c_ps"], q["delay"])
        Hm = sliding_model(ff[:n_s], fs, *args)
        return Hm if rest is None else np.concatenate((Hm, rest_model(ff[n_s:], fs, *args)))

    fr, co = prior.frame, prior.coarse
    x0 = {"K_ac": co.K_ac_N_per_V, "M": fr.m_kg, "mode_hz": fr.mode_hz, "zeta": fr.zeta,
          "k_ps": co.k_presliding_N_per_m, "c_ps": co.c_presliding_N_s_per_m, "delay": 0.0}
    x0.update(_mode_start(sliding, m_c, co.K_ac_N_per_V, fs, (150.0, 400.0)))
    for name in fixed:
        x0.pop(name)
    positive = [n for n in x0 if n != "delay"]
    fit = fit_frf(model, x0, f_all, H_all, s_all, positive=positive, scales={"delay": 1e-6})
    return CoarseResult(sliding=sliding, rest=rest, fit=fit, m_c_kg=m_c, m_b_kg=m_b, fixed=fixed,
                        fit_band_hz=tuple(fit_band_hz))


def _mode_start(frf: Frf, m_c: float, K0: float, fs: float, band_hz: tuple[float, float]) -> dict[str, float]:
    """Start values (K_ac, mode_hz, zeta, M) by Levy's linear least squares in ``band_hz``: with
    G = H m_c s^2 / K0 (the hold's half sample removed), G (d2 s^2 + d1 s + 1) = n2 s^2 + n1 s + n0 is
    linear in the five coefficients (rows weighted by 1 / sigma of G). The pole is the frame's mode,
    the zero's frequency gives M = m_c / ((w_p / w_z)^2 - 1). Empty if the data show no mode."""
    f, H, sd = frf.f_hz, frf.H, frf.H_std
    inside = (f >= band_hz[0]) & (f <= band_hz[1]) & np.isfinite(H)
    if np.count_nonzero(inside) < 8:
        return {}
    s = 2j * np.pi * f[inside]
    G = H[inside] * m_c * s * s / K0 * np.exp(s * 0.5 / fs)
    wgt = 1.0 / np.maximum(sd[inside] / np.abs(H[inside]) * np.abs(G), 1e-3 * np.abs(G))
    A = np.column_stack((np.ones_like(s), s, s * s, -G * s, -G * s * s)) * wgt[:, None]
    b = G * wgt
    theta, *_ = np.linalg.lstsq(np.vstack((A.real, A.imag)), np.concatenate((b.real, b.imag)), rcond=None)
    n0, _, n2, d1, d2 = theta
    if not (n0 > 0 and n2 > 0 and d2 > 0 and d1 > 0):
        return {}
    wp, wz = 1 / math.sqrt(d2), math.sqrt(n0 / n2)
    out = {"K_ac": K0 * n0, "mode_hz": wp / TWO_PI, "zeta": d1 * wp / 2}
    if wp > wz:
        out["M"] = m_c / ((wp / wz) ** 2 - 1)
    return out


def identify_coarse(session: Session, plan: CoarsePlan | None = None, m_c_kg: float | None = None,
                    rest: bool = True) -> CoarseResult:
    """Both measurements (``rest``: also the one at rest) and the joint fit."""
    plan = plan or CoarsePlan()
    m_c = session.prior.coarse.m_c_kg if m_c_kg is None else m_c_kg
    sliding = measure_sliding(session, plan, m_c)
    at_rest = measure_rest(session, plan) if rest else None
    return fit_coarse(session.prior, sliding, at_rest, m_c, (plan.band_hz[0], plan.band_hz[1]))
