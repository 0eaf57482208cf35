"""LTI helpers of the design and the controller's plant model (2)-(10).

Frequency responses, loop margins and coefficient conversion (SISO python-control systems,
continuous or discrete), the zero-order hold with the command delay d (the timing contract,
dsa_mj/rig.py; docs/design.md §11), then the plant model the controllers are designed on: K_af P_f (4),
K_ac P_c (5), the state space (8)-(9) and the observability determinant (10). SI units.
"""

from __future__ import annotations

import math
import warnings

import control as ct
import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from dsa_mj.design.failure import DesignError
from dsa_mj.design.params import NominalModel

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def tf_coeffs(sys: ct.TransferFunction) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(num, den) of a SISO transfer function, descending powers, normalised to den[0] = 1."""
    num = np.atleast_1d(np.asarray(sys.num[0][0], dtype=float))
    den = np.atleast_1d(np.asarray(sys.den[0][0], dtype=float))
    num, den = num / den[0], den / den[0]
    num = np.concatenate([np.zeros(len(den) - len(num)), num])  # same length (proper systems)
    return tuple(float(v) for v in num), tuple(float(v) for v in den)


def freq_response(sys: ct.LTI, f_hz: float | np.ndarray) -> np.ndarray:
    """Complex frequency response of a SISO system at f_hz (Hz), continuous or discrete; shape (N,)."""
    w = TWO_PI * np.atleast_1d(np.asarray(f_hz, dtype=float))
    return np.asarray(sys(np.exp(1j * w * sys.dt) if sys.isdtime() else 1j * w)).reshape(-1)


def db(x: complex | np.ndarray) -> float | np.ndarray:
    """20 log10 |x|, dB."""
    return 20.0 * np.log10(np.abs(x))


#: the band in which :func:`grid_crossings` looks for the crossings of a loop gain, Hz: from 1e-4 Hz
#: (an integrator's |L| is far above 1 there for any loop these designs meet) to the Nyquist
#: frequency of a discrete loop, or 1 MHz for a continuous one
CROSSING_SEARCH_HZ = (1e-4, 1e6)
#: python-control's gain crossovers are kept if |L| is within this of 1 at each of them (at the
#: nominal rig's loops it is within 1e-7); otherwise none of its crossings are
CROSSING_TOL = 1e-6


def crossing_band_hz(L: ct.LTI) -> tuple[float, float]:
    """(low, high) of the search band of :func:`grid_crossings` for L, Hz."""
    lo, hi = CROSSING_SEARCH_HZ
    return lo, (0.5 / L.dt * 0.999 if L.isdtime() else hi)


def grid_crossings(L: ct.LTI) -> tuple[np.ndarray, np.ndarray]:
    """(wgc, wpc) in rad/s: where |L| = 1 and where L crosses the negative real axis, on a log grid of
    the band :func:`crossing_band_hz` refined by root finding (brentq on log |L| and on arg(-L)).

    The check behind :func:`margins`: python-control's polynomial method loses crossings that are
    there, or returns some that are not, when L has a pole at z ~ 0 (the ZOH of a coil lag tau << Ts:
    e^{-Ts/tau} ~ 1e-218 for tau_coil_s = 1e-7 s at 20 kHz; at 1e-6 s it returned |L| = 2.3 at a
    "crossover")."""
    lo, hi = crossing_band_hz(L)
    log_f = np.linspace(math.log(lo), math.log(hi), 8000)
    resp = freq_response(L, np.exp(log_f))

    def log_gain(lf: float) -> float:  # log |L|: 0 at a gain crossover
        return math.log(abs(freq_response(L, math.exp(lf))[0]))

    def phase(lf: float) -> float:  # arg(-L), rad: 0 where L crosses the negative real axis
        return float(np.angle(-freq_response(L, math.exp(lf))[0]))

    def roots(values: np.ndarray, fun) -> list[float]:
        """Roots of fun between grid points where ``values`` (fun on the grid) change sign; a sign
        change fun itself does not confirm at the two points (rounding on a plateau) is none."""
        out = []
        for i in np.nonzero(values[:-1] * values[1:] < 0)[0]:
            a, b = log_f[i], log_f[i + 1]
            if fun(a) * fun(b) < 0:
                out.append(math.exp(brentq(fun, a, b)))
        return out

    wgc = roots(np.log(np.abs(resp)), log_gain)
    arg = np.angle(-resp)
    arg[np.abs(arg) > 0.5 * math.pi] = np.nan  # the jump where L crosses the positive real axis: none
    wpc = roots(arg, phase)
    return TWO_PI * np.array(wgc), TWO_PI * np.array(wpc)


def _trusted(L: ct.LTI, wgc: np.ndarray) -> bool:
    """Are python-control's gain crossovers crossovers (|L| = 1 at each, within CROSSING_TOL)?"""
    if wgc.size == 0:
        return False
    return bool(np.all(np.abs(np.abs(freq_response(L, wgc / TWO_PI)) - 1.0) < CROSSING_TOL))


def margins(L: ct.LTI, name: str = "the loop") -> dict[str, float]:
    """Crossover (Hz), phase margin (deg), gain margins (dB) and peak |S| (dB) of a loop gain L.

    gain_margin_up_db: how much the gain may rise before instability (inf if never), at the phase
    crossover gain_margin_up_hz (nan if none);
    gain_margin_down_db: how much it may fall (these loops are conditionally stable: the fine
    plant's resonance takes the phase through -180 deg below the crossover), inf if never.
    The crossings are python-control's (``stability_margins``) if it finds a gain crossover and
    |L| = 1 at each (CROSSING_TOL); otherwise :func:`grid_crossings`', with its
    conventions (pm = arg L + 180 deg in [-180, 180), gm = 1/|L| at a phase crossover).
    DesignError, naming the loop (``name``), if |L| does not cross 1 in the band.
    """
    with warnings.catch_warnings():
        # 'best' falls back from the ill-conditioned 'poly' root finding to 'frd' and says so
        warnings.filterwarnings("ignore", message="stability_margins: Falling back")
        gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(L, returnall=True)
    gm = np.atleast_1d(np.asarray(gm, dtype=float))
    pm, wgc, wpc = np.atleast_1d(pm), np.atleast_1d(wgc), np.atleast_1d(wpc)
    if not _trusted(L, wgc.astype(float)):
        wgc, wpc = grid_crossings(L)
        if wgc.size == 0:
            lo, hi = crossing_band_hz(L)
            if abs(freq_response(L, hi)[0]) > 1.0:
                where = f"above 1 up to the Nyquist frequency, {hi / 0.999:.4g} Hz" if L.isdtime() \
                    else f"above 1 up to {hi:g} Hz"
            else:
                where = f"below 1 down to {lo:g} Hz"
            raise DesignError(f"{name}'s gain |L| stays {where}: no crossover")
        pm = np.remainder(np.angle(freq_response(L, wgc / TWO_PI), deg=True), 360.0) - 180.0
        gm = 1.0 / np.abs(freq_response(L, wpc / TWO_PI)) if wpc.size else np.zeros(0)
    i = int(np.argmax(wgc))  # the (last) crossover, where |L| falls through 1 for good
    wpc = np.asarray(wpc, dtype=float)
    up, down = gm[gm > 1.0], gm[gm < 1.0]
    w_up = wpc[gm > 1.0]
    nyquist_hz = 0.5 / L.dt if L.isdtime() else 1e6
    f = np.logspace(-1, math.log10(nyquist_hz * 0.999), 4000)
    ms = float(np.max(db(1.0 / (1.0 + freq_response(L, f)))))
    return {
        "crossover_hz": float(wgc[i]) / TWO_PI,
        "phase_margin_deg": float(pm[i]),
        "gain_margin_up_db": float(20 * np.log10(up.min())) if up.size else math.inf,
        "gain_margin_up_hz": float(w_up[np.argmin(up)]) / TWO_PI if up.size else math.nan,
        "gain_margin_down_db": float(-20 * np.log10(down.max())) if down.size else math.inf,
        "peak_sensitivity_db": ms,
    }


def zoh_with_delay(A: np.ndarray, B: np.ndarray, ts: float, delay_s: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, B0, B1) of x' = A x + B u behind a zero-order hold whose input switches d = delay_s after
    each sample (0 <= d < ts): x[n+1] = Ad x[n] + B0 u[n] + B1 u[n-1], exactly, with

        Ad = e^{A Ts},  B0 = int_0^{Ts-d} e^{A s} ds B,  B1 = e^{A (Ts-d)} int_0^d e^{A s} ds B

    (u[n-1] is held over [n Ts, n Ts + d), u[n] over the rest). B0 + B1 is the hold without delay.
    d = 0: B0 = Bd, B1 = 0. Each integral is a block of one matrix exponential (Van Loan).
    """
    if not (0.0 <= delay_s < ts):
        raise ValueError(f"the command delay must be 0 <= d < Ts = {ts:g} s, got {delay_s!r} s")
    A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape

    def phi_gamma(t: float) -> tuple[np.ndarray, np.ndarray]:  # (e^{A t}, int_0^t e^{A s} ds B)
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = A * t, B * t
        E = sla.expm(M)
        return E[:n, :n], E[:n, n:]

    Ad, Bd = phi_gamma(ts)
    if delay_s == 0.0:
        return Ad, Bd, np.zeros_like(Bd)
    phi_0, B0 = phi_gamma(ts - delay_s)
    _, gamma_d = phi_gamma(delay_s)
    return Ad, B0, phi_0 @ gamma_d


def sample_with_delay(sys: ct.LTI, ts: float, delay_s: float) -> ct.LTI:
    """A continuous SISO plant behind the DAC's zero-order hold with the command delay d (s), discrete.

    d = 0: python-control's ``sample_system(sys, ts, "zoh")``, unchanged. d > 0: the exact model
    of :func:`zoh_with_delay` with u[n-1] as an extra state, [x; u[n-1]] (y[n] = C x[n] + D u[n-1]:
    at n Ts the DAC still holds u[n-1]), as a transfer function of order n + 1.
    """
    if delay_s == 0.0:
        return ct.sample_system(sys, ts, "zoh")
    ss = ct.ss(sys)
    A, B, C, D = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (ss.A, ss.B, ss.C, ss.D))
    Ad, B0, B1 = zoh_with_delay(A, B, ts, delay_s)
    n = A.shape[0]
    A_aug = np.zeros((n + 1, n + 1))
    A_aug[:n, :n], A_aug[:n, n:] = Ad, B1
    B_aug = np.vstack([B0, [[1.0]]])
    C_aug = np.hstack([C, D])
    return ct.tf(ct.ss(A_aug, B_aug, C_aug, 0.0, ts))


def as_matrix(a: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """A 2-D array as a tuple of tuples of floats (for the frozen design records)."""
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(a))


def as_vector(a: np.ndarray) -> tuple[float, ...]:
    """An array, flattened, as a tuple of floats (for the frozen design records)."""
    return tuple(float(v) for v in np.asarray(a, dtype=float).reshape(-1))


def poles_in_hz(p: np.ndarray) -> tuple[tuple[float, float], ...]:
    """Poles (rad/s) as (real, imag) pairs in Hz, sorted by real part then imaginary part."""
    p = sorted(np.asarray(p, dtype=complex) / TWO_PI, key=lambda z: (z.real, z.imag))
    return tuple((float(z.real), float(z.imag)) for z in p)


# --------------------------------------------------------------------------------------------
# Plant model (2)-(9)
# --------------------------------------------------------------------------------------------


def fine_plant_tf(model: NominalModel, tau_coil_s: float = 0.0) -> ct.TransferFunction:
    """K_af P_f(s) = K_af / (m_f s^2 + c s + k) (4), u_f (V) -> x_f (m); optional coil lag 1/(tau s + 1)."""
    s = ct.tf("s")
    P = model.K_af / (model.m_f * s**2 + model.c * s + model.k)
    return P / (tau_coil_s * s + 1) if tau_coil_s > 0 else P


def fine_plant_sampled(model: NominalModel, ts: float, tau_coil_s: float = 0.0,
                       delay_s: float = 0.0) -> ct.LTI:
    """K_af P_f (4) with the coil lag behind the DAC's hold with the command delay d, discrete
    (:func:`sample_with_delay`): the sampled-data plant the fine loop's margins are read on."""
    return sample_with_delay(fine_plant_tf(model, tau_coil_s), ts, delay_s)


def coarse_plant_tf(model: NominalModel) -> ct.TransferFunction:
    """K_ac P_c(s) = K_ac / (m_c s^2) (5), u_c (V) -> x_c (m)."""
    s = ct.tf("s")
    return model.K_ac / (model.m_c * s**2)


def dsa_state_space(model: NominalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of (8)-(9): x_ss = [x_f, xdot_f, x_c, xdot_c] (m, m/s), u_ss = [u_f, u_c] (V), y = x_f.

    Shapes (4, 4), (4, 2), (1, 4).
    """
    m_f, k, c = model.m_f, model.k, model.c
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-k / m_f, -c / m_f, k / m_f, c / m_f],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, 0.0],
    ])
    B = np.array([[0.0, 0.0], [model.K_af / m_f, 0.0], [0.0, 0.0], [0.0, model.K_ac / model.m_c]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    return A, B, C


def observability_determinant(model: NominalModel) -> float:
    """|U_o| = det [C; CA; CA^2; CA^3] of (10) for model (9); equals k^2/m_f^2 (1/s^4)."""
    A, _, C = dsa_state_space(model)
    return float(np.linalg.det(ct.obsv(A, C)))
