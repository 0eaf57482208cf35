"""Continuous-time design of the paper's control system (Sec. 4.1-4.5) and its discretisation.

Every number is derived from the controller's plant model (:class:`PlantModel`, Table 1), the
paper's design constants (:class:`DesignParams`, Sec. 4) and the rig (:class:`RigParams`: fs, the
coil lag, the friction bound, the actuator limits). Units are SI throughout: m, s, V, N; frequencies
are stated in Hz where a name ends in ``_hz`` and in rad/s otherwise.

What is designed here, with the paper's equation numbers:

* fine loop: the tamed PID (12) on K_af P_f (4), discretised by Tustin prewarped at the crossover;
  margins and sensitivities of the continuous design and of the sampled-data loop (ZOH + coil lag);
* observer: model (8)-(9), observability (10), the Kalman filter of MATLAB ``kalmd`` for noise (11);
* coarse loop: augmented model (17)-(18) with the LPF (15)-(16), sliding surface (22), equivalent
  control (20), sliding dynamics (21), the switching-gain bound (26) and the smoothed switching
  law (24); the shaping filter G_ffc (Sec. 4.4);
* benchmark: the lead-lag compensator on K_ac P_c (5) (Sec. 4.5).

:func:`make_design` collects the discrete-time coefficients the 20 kHz blocks in
:mod:`dsa_mj.control` need into one frozen :class:`Design`. :func:`print_design` is ``dsa-mj design``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import control as ct
import numpy as np
import scipy.linalg as sla
import scipy.signal as sps

from dsa_mj.params import DesignParams, PlantModel, RigParams

#: frequencies at which the paper states the fine-loop sensitivity (Sec. 4.2, Fig. 8), Hz.
SENSITIVITY_CHECK_HZ = (40.0, 80.0)
#: upper end of the band where G_ffc must invert the sliding dynamics (Sec. 4.3: ~15 Hz), Hz.
GFFC_CHECK_BAND_HZ = 15.0

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def _tf_coeffs(sys: ct.TransferFunction) -> tuple[tuple[float, ...], tuple[float, ...]]:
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


def _db(x: complex | np.ndarray) -> float | np.ndarray:
    return 20.0 * np.log10(np.abs(x))


def _margins(L: ct.LTI) -> dict[str, float]:
    """Crossover (Hz), phase margin (deg), gain margins (dB) and peak |S| (dB) of a loop gain L.

    gain_margin_up_db: how much the gain may rise before instability (inf if never);
    gain_margin_down_db: how much it may fall (these loops are conditionally stable: the fine
    plant's resonance takes the phase through -180 deg below the crossover), inf if never.
    """
    with warnings.catch_warnings():
        # 'best' falls back from the ill-conditioned 'poly' root finding to 'frd' and says so
        warnings.filterwarnings("ignore", message="stability_margins: Falling back")
        gm, pm, _sm, _wpc, wgc, _wms = ct.stability_margins(L, returnall=True)
    gm = np.atleast_1d(np.asarray(gm, dtype=float))
    pm, wgc = np.atleast_1d(pm), np.atleast_1d(wgc)
    if wgc.size == 0:
        raise ValueError("loop gain has no crossover")
    i = int(np.argmax(wgc))  # the (last) crossover, where |L| falls through 1 for good
    up, down = gm[gm > 1.0], gm[gm < 1.0]
    nyquist_hz = 0.5 / L.dt if L.isdtime() else 1e6
    f = np.logspace(-1, math.log10(nyquist_hz * 0.999), 4000)
    ms = float(np.max(_db(1.0 / (1.0 + freq_response(L, f)))))
    return {
        "crossover_hz": float(wgc[i]) / TWO_PI,
        "phase_margin_deg": float(pm[i]),
        "gain_margin_up_db": float(20 * np.log10(up.min())) if up.size else math.inf,
        "gain_margin_down_db": float(-20 * np.log10(down.max())) if down.size else math.inf,
        "peak_sensitivity_db": ms,
    }


def _mat(a: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(a))


def _vec(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(a, dtype=float).reshape(-1))


def _poles_hz(p: np.ndarray) -> tuple[tuple[float, float], ...]:
    """Poles (rad/s) as (real, imag) pairs in Hz, sorted by real part then imaginary part."""
    p = sorted(np.asarray(p, dtype=complex) / TWO_PI, key=lambda z: (z.real, z.imag))
    return tuple((float(z.real), float(z.imag)) for z in p)


# --------------------------------------------------------------------------------------------
# Plant model (2)-(9)
# --------------------------------------------------------------------------------------------


def fine_plant_tf(model: PlantModel, tau_coil_s: float = 0.0) -> ct.TransferFunction:
    """K_af P_f(s) = K_af / (m_f s^2 + c s + k) (4), u_f (V) -> x_f (m); optional coil lag 1/(tau s + 1)."""
    s = ct.tf("s")
    P = model.K_af / (model.m_f * s**2 + model.c * s + model.k)
    return P / (tau_coil_s * s + 1) if tau_coil_s > 0 else P


def coarse_plant_tf(model: PlantModel) -> ct.TransferFunction:
    """K_ac P_c(s) = K_ac / (m_c s^2) (5), u_c (V) -> x_c (m)."""
    s = ct.tf("s")
    return model.K_ac / (model.m_c * s**2)


def dsa_state_space(model: PlantModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def observability_determinant(model: PlantModel) -> float:
    """|U_o| = det [C; CA; CA^2; CA^3] of (10) for model (9); equals k^2/m_f^2 (1/s^4)."""
    A, _, C = dsa_state_space(model)
    return float(np.linalg.det(ct.obsv(A, C)))


# --------------------------------------------------------------------------------------------
# Fine loop: tamed PID (12)
# --------------------------------------------------------------------------------------------


def tamed_pid_tf(params: DesignParams) -> ct.TransferFunction:
    """C_PID(s) = K (s + 2 pi f_z1)(s + 2 pi f_z2) / (s (s + 2 pi f_p)) (12), e (m) -> u_f (V)."""
    s = ct.tf("s")
    z1, z2 = (TWO_PI * f for f in params.pid_zeros_hz)
    p = TWO_PI * params.pid_pole_hz
    return params.pid_gain * (s + z1) * (s + z2) / (s * (s + p))


@dataclass(frozen=True)
class PIDDesign:
    """Tamed PID (12), continuous and discrete, with the fine loop's margins.

    Discretisation: Tustin (bilinear) prewarped at the continuous crossover. It keeps the integrator
    at z = 1 and the controller's gain and phase exact at the crossover, where the phase margin is
    decided; the controller is biproper, so Tustin adds no delay (ZOH of a controller would add Ts/2).
    The DAC hold is a property of the plant and is in the sampled-data check: the discrete PID with
    the ZOH-discretised K_af P_f(s)/(tau s + 1), tau = L/R of the coil (a known, modelled lag of the
    rig, 5 deg at 1 kHz, so it belongs in the check; the margin without it is reported as well).
    The ~6 kHz second mode is left out of the controller model, as in the paper.

    b, a: u_pid[n] = (b0 + b1 z^-1 + b2 z^-2)/(1 + a1 z^-1 + a2 z^-2) e[n], e = r - x_f (m -> V).
    """

    gain: float
    zeros_hz: tuple[float, float]
    pole_hz: float
    method: str
    prewarp_hz: float
    tau_coil_s: float  #: the coil lag in the sampled-data check, s
    b: tuple[float, float, float]
    a: tuple[float, float, float]
    crossover_hz: float
    phase_margin_deg: float
    peak_sensitivity_db: float
    sensitivity_db_40hz: float
    sensitivity_db_80hz: float
    crossover_sampled_hz: float
    phase_margin_sampled_deg: float
    gain_margin_sampled_db: float  #: upward gain margin of the sampled loop
    phase_margin_sampled_no_coil_deg: float
    peak_sensitivity_sampled_db: float
    sensitivity_sampled_db_40hz: float
    sensitivity_sampled_db_80hz: float


def design_pid(model: PlantModel, params: DesignParams, ts: float, tau_coil_s: float) -> PIDDesign:
    """The tamed PID (12), its Tustin discretisation and the margins (continuous and sampled-data)."""
    C = tamed_pid_tf(params)
    P = fine_plant_tf(model)
    cont = _margins(C * P)
    S = ct.feedback(1, C * P)
    s40, s80 = (float(_db(freq_response(S, f))[0]) for f in SENSITIVITY_CHECK_HZ)
    w_pre = TWO_PI * cont["crossover_hz"]
    Cd = ct.sample_system(C, ts, "tustin", prewarp_frequency=w_pre)
    b, a = _tf_coeffs(Cd)
    Pd = ct.sample_system(fine_plant_tf(model, tau_coil_s), ts, "zoh")
    Pd0 = ct.sample_system(P, ts, "zoh")
    sd = _margins(Cd * Pd)
    sd0 = _margins(Cd * Pd0)
    Sd = ct.feedback(1, Cd * Pd)
    sd40, sd80 = (float(_db(freq_response(Sd, f))[0]) for f in SENSITIVITY_CHECK_HZ)
    return PIDDesign(
        gain=params.pid_gain, zeros_hz=tuple(params.pid_zeros_hz), pole_hz=params.pid_pole_hz,
        method="tustin", prewarp_hz=cont["crossover_hz"], tau_coil_s=tau_coil_s,
        b=b, a=a,  # type: ignore[arg-type]
        crossover_hz=cont["crossover_hz"], phase_margin_deg=cont["phase_margin_deg"],
        peak_sensitivity_db=cont["peak_sensitivity_db"],
        sensitivity_db_40hz=s40, sensitivity_db_80hz=s80,
        crossover_sampled_hz=sd["crossover_hz"], phase_margin_sampled_deg=sd["phase_margin_deg"],
        gain_margin_sampled_db=sd["gain_margin_up_db"],
        phase_margin_sampled_no_coil_deg=sd0["phase_margin_deg"],
        peak_sensitivity_sampled_db=sd["peak_sensitivity_db"],
        sensitivity_sampled_db_40hz=sd40, sensitivity_sampled_db_80hz=sd80,
    )


def pid_discrete_tf(pid: PIDDesign, ts: float) -> ct.TransferFunction:
    """The discrete tamed PID of ``pid`` as a python-control transfer function (dt = ts)."""
    return ct.tf(list(pid.b), list(pid.a), ts)


# --------------------------------------------------------------------------------------------
# Observer: kalmd for (8)-(9) with noise (11)
# --------------------------------------------------------------------------------------------


def van_loan(A: np.ndarray, G: np.ndarray, Q: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Qd): Ad = e^{A Ts}, Qd = int_0^Ts e^{A t} G Q G^T e^{A^T t} dt (Van Loan, 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = G @ Q @ G.T
    M[n:, n:] = A.T
    E = sla.expm(M * ts)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


@dataclass(frozen=True)
class KalmanDesign:
    """Steady-state discrete Kalman filter equivalent to MATLAB ``kalmd(ss(A,[B B],C,0), Q, n, Ts)``.

    Model (8) with process noise w entering through B (E[ww^T] = diag(q1, q2), V^2) and measurement
    noise v on y = x_f (E[v^2] = n, m^2), discretised with a zero-order hold on u:
        x[n+1] = Ad x[n] + Bd u[n] + w_d[n],  E[w_d w_d^T] = Qd (Van Loan),  y[n] = C x[n] + v[n],  Rd = n/Ts.
    P (predicted covariance) solves the discrete Riccati equation; M = P C^T (C P C^T + Rd)^-1.

    The runtime uses the *current* estimate (measurement at tick n is in the control at tick n):
        x[n|n]   = x[n|n-1] + M (y[n] - C x[n|n-1])
        x[n+1|n] = Ad x[n|n] + Bd u[n]
    L = Ad M is the gain of the equivalent one-step predictor (kalmd's L). P_current = (I - M C) P.
    error_poles_hz: eigenvalues of (I - M C) Ad mapped to s = ln(z)/Ts, in Hz (real, imag).
    """

    ts: float
    Ad: tuple[tuple[float, ...], ...]
    Bd: tuple[tuple[float, ...], ...]
    C: tuple[float, ...]
    Qd: tuple[tuple[float, ...], ...]
    Rd: float
    P: tuple[tuple[float, ...], ...]
    P_current: tuple[tuple[float, ...], ...]
    M: tuple[float, ...]
    L: tuple[float, ...]
    error_poles_hz: tuple[tuple[float, float], ...]
    uses_current_estimate: bool = True


def _polish_riccati(P: np.ndarray, Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, Rd: float,
                    max_iter: int = 5000, rtol: float = 1e-14) -> np.ndarray:
    """Refine a DARE solution by the Riccati recursion (Joseph form) until the gain stops moving.

    Qd spans 13 decades here (x_f in nm, xdot_c in cm/s), and scipy's Schur solution leaves a
    ~1e-6 relative error in the small entries that set the gain; the recursion is contractive
    (rate = the squared slowest error pole, ~0.88 per step) and removes it.
    """
    eye = np.eye(P.shape[0])
    M_old = None
    for _ in range(max_iter):
        M = (P @ C.T) / ((C @ P @ C.T).item() + Rd)
        IMC = eye - M @ C
        P = Ad @ (IMC @ P @ IMC.T + Rd * (M @ M.T)) @ Ad.T + Qd
        P = 0.5 * (P + P.T)
        if M_old is not None and np.max(np.abs(M - M_old) / np.abs(M_old)) < rtol:
            break
        M_old = M
    return P


def design_kalman(model: PlantModel, params: DesignParams, ts: float) -> KalmanDesign:
    """kalmd for (8)-(9), (11) at sampling period ts (s)."""
    A, B, C = dsa_state_space(model)
    Q = np.diag([params.kalman_q1_V2, params.kalman_q2_V2])
    Ad, Qd = van_loan(A, B, Q, ts)
    sysd = ct.sample_system(ct.ss(A, B, C, 0), ts, "zoh")
    Bd = np.asarray(sysd.B)
    Rd = params.kalman_n_m2 / ts
    P = _polish_riccati(sla.solve_discrete_are(Ad.T, C.T, Qd, np.array([[Rd]])), Ad, C, Qd, Rd)
    M = (P @ C.T).reshape(-1) / ((C @ P @ C.T).item() + Rd)
    IMC = np.eye(4) - np.outer(M, C)
    z = np.linalg.eigvals(IMC @ Ad).astype(complex)
    return KalmanDesign(
        ts=ts, Ad=_mat(Ad), Bd=_mat(Bd), C=_vec(C), Qd=_mat(Qd), Rd=float(Rd), P=_mat(P),
        P_current=_mat(IMC @ P), M=_vec(M), L=_vec(Ad @ M), error_poles_hz=_poles_hz(np.log(z) / ts),
    )


def kalman_gain_filterpy(kd: KalmanDesign, n_steps: int = 3000) -> np.ndarray:
    """Gain (4,) of a time-varying ``filterpy.kalman.KalmanFilter`` on (Ad, Bd, C, Qd, Rd) after n_steps.

    An independent cross-check of the Riccati solution: from P0 = Qd + I*1e-6 the filter's gain
    K_n = P[n|n-1] C^T (C P[n|n-1] C^T + Rd)^-1 converges to the steady-state M.
    """
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=4, dim_z=1, dim_u=2)
    kf.F = np.array(kd.Ad)
    kf.B = np.array(kd.Bd)
    kf.H = np.array(kd.C).reshape(1, 4)
    kf.Q = np.array(kd.Qd)
    kf.R = np.array([[kd.Rd]])
    kf.P = np.array(kd.Qd) + np.eye(4) * 1e-6
    u = np.zeros(2)
    for _ in range(n_steps):
        kf.predict(u=u)
        kf.update(np.zeros(1))
    return np.asarray(kf.K).reshape(-1)


# --------------------------------------------------------------------------------------------
# The fine loop as implemented: PID + Kalman-based decoupling (Sec. 4.4)
# --------------------------------------------------------------------------------------------


def decoupling_pole(lpf_hz: float | None, ts: float) -> float:
    """a of the one-pole low-pass q[n] = a q[n-1] + (1 - a) s[n] (a = e^{-2 pi f Ts}; 0 = no filter)."""
    return 0.0 if not lpf_hz else math.exp(-TWO_PI * lpf_hz * ts)


def implemented_fine_controller(model: PlantModel, pid: PIDDesign, kd: KalmanDesign, lpf_hz: float | None,
                                ts: float) -> ct.StateSpace:
    """y[n] -> u_f[n] of the runtime's fine part with r = 0 and u_c = 0, as a discrete state space.

        x[n|n] = (I - M C)(Ad x[n-1|n-1] + Bd [u_f[n-1], 0]) + M y[n]               Kalman filter
        s[n]   = -(k xhat_c[n|n] + c xhatdot_c[n|n])                              coupling force (6)
        q[n]   = a q[n-1] + (1 - a) s[n]                                          decoupling low-pass
        u_f[n] = C_PID(z) (-y[n]) + q[n] / K_af                                   (12) + decoupling
    States [x[n-1|n-1] (4), u_f[n-1], q[n-1], PID (2)]. The loop seen at x_f is L = -K P.
    """
    Ad, Bd = np.array(kd.Ad), np.array(kd.Bd)
    M, C = np.array(kd.M).reshape(4, 1), np.array(kd.C).reshape(1, 4)
    IMC = np.eye(4) - M @ C
    F, G = IMC @ Ad, IMC @ Bd[:, [0]]
    pss = ct.ss(pid_discrete_tf(pid, ts))
    Ap, Bp, Cp, Dp = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (pss.A, pss.B, pss.C, pss.D))
    npid = Ap.shape[0]
    a = decoupling_pole(lpf_hz, ts)
    dec = np.array([[0.0, 0.0, -model.k, -model.c]])  # s = dec x[n|n]
    n = 6 + npid
    # s[n] = sx xprev + su uprev + sy y
    sx, su, sy = dec @ F, (dec @ G).item(), (dec @ M).item()
    Cc = np.zeros((1, n))
    Cc[0, :4] = (1 - a) * sx / model.K_af
    Cc[0, 4] = (1 - a) * su / model.K_af
    Cc[0, 5] = a / model.K_af
    Cc[0, 6:] = Cp
    Dc = np.array([[(1 - a) * sy / model.K_af - Dp.item()]])
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:4, :4], A[:4, [4]], B[:4] = F, G, M
    A[4], B[4] = Cc[0], Dc[0]
    A[5, :4], A[5, 4], A[5, 5], B[5, 0] = (1 - a) * sx[0], (1 - a) * su, a, (1 - a) * sy
    A[6:, 6:], B[6:] = Ap, -Bp
    return ct.ss(A, B, Cc, Dc, ts)


@dataclass(frozen=True)
class DecouplingDesign:
    """The decoupling of Sec. 4.4 and the fine loop it makes with the PID (sampled data).

    Runtime: u_f = u_pid + (m_f r'' + q)/K_af, q = LPF[k (r - xhat_c) + c (r' - xhat_c')], i.e. the
    fine feedforward (m_f r'' + c r' + k r)/K_af plus the decoupling -(k xhat_c + c xhatdot_c)/K_af,
    with the estimated coupling force low-passed (lpf_hz; pole a). The loop seen at x_f
    (:func:`implemented_fine_controller` with the ZOH plant and coil lag) has peak |S| and |S| at
    40/80 Hz below; *_unfiltered the same for the literal structure (no low-pass), for comparison.
    """

    lpf_hz: float
    pole: float
    peak_sensitivity_db: float
    peak_sensitivity_hz: float
    sensitivity_db_40hz: float
    sensitivity_db_80hz: float
    peak_sensitivity_unfiltered_db: float
    sensitivity_unfiltered_db_40hz: float
    sensitivity_unfiltered_db_80hz: float


def implemented_fine_sensitivity(model: PlantModel, pid: PIDDesign, kd: KalmanDesign, lpf_hz: float | None,
                                 ts: float) -> ct.StateSpace:
    """S = y/d for an output disturbance d on x_f, fine loop as implemented (ZOH plant + coil lag)."""
    K = implemented_fine_controller(model, pid, kd, lpf_hz, ts)
    P = ct.sample_system(fine_plant_tf(model, pid.tau_coil_s), ts, "zoh")
    return ct.feedback(1, -K * P)


def design_decoupling(model: PlantModel, params: DesignParams, pid: PIDDesign, kd: KalmanDesign,
                      ts: float) -> DecouplingDesign:
    """Peak and low-frequency sensitivity of the implemented fine loop, with and without the low-pass."""
    f = np.logspace(0, math.log10(0.499 / ts), 1500)
    out = {}
    for tag, lpf in (("", params.decoupling_lpf_hz), ("_unfiltered", None)):
        S = implemented_fine_sensitivity(model, pid, kd, lpf, ts)
        if np.max(np.abs(ct.poles(S))) >= 1.0:
            raise ValueError(f"the fine loop with decoupling{tag or ''} is unstable")
        mag = np.abs(freq_response(S, f))
        i = int(np.argmax(mag))
        out[f"peak_sensitivity{tag}_db"] = float(_db(mag[i]))
        if not tag:
            out["peak_sensitivity_hz"] = float(f[i])
        for fc in SENSITIVITY_CHECK_HZ:
            out[f"sensitivity{tag}_db_{fc:.0f}hz"] = float(_db(freq_response(S, fc))[0])
    lpf_hz = params.decoupling_lpf_hz
    return DecouplingDesign(lpf_hz=lpf_hz, pole=decoupling_pole(lpf_hz, ts), **out)


# --------------------------------------------------------------------------------------------
# Coarse loop: sliding mode control (13)-(26)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentedModel:
    """(17)-(18): x_a = [e_i, x_c, xdot_c, x_lpf1, x_lpf2] (m s, m, m/s, -, -); shapes (5,5), (5,1)."""

    A_a: np.ndarray
    B_au: np.ndarray
    B_ar: np.ndarray
    B_ad: np.ndarray
    A_lpf: np.ndarray
    B_lpf: np.ndarray
    C_lpf: np.ndarray


def augmented_model(model: PlantModel, params: DesignParams) -> AugmentedModel:
    """Coarse model (13)-(14) with the integrator of e_c = r_c - x_c and the LPF (15)-(16): (17)-(18)."""
    A_c = np.array([[0.0, 1.0], [0.0, 0.0]])
    B_cu = np.array([[0.0], [model.K_ac / model.m_c]])
    B_cd = np.array([[0.0], [1.0 / model.m_c]])
    C_c = np.array([[1.0, 0.0]])
    A_lpf = np.array(params.lpf_A, dtype=float)
    B_lpf = np.array(params.lpf_B, dtype=float).reshape(2, 1)
    C_lpf = np.array(params.lpf_C, dtype=float).reshape(1, 2)
    A_a = np.zeros((5, 5))
    A_a[0, 1:3] = -C_c
    A_a[1:3, 1:3] = A_c
    A_a[1:3, 3:5] = B_cu @ C_lpf
    A_a[3:5, 3:5] = A_lpf
    B_au = np.zeros((5, 1))
    B_au[3:5] = B_lpf
    B_ar = np.zeros((5, 1))
    B_ar[0, 0] = 1.0
    B_ad = np.zeros((5, 1))
    B_ad[1:3] = B_cd
    return AugmentedModel(A_a, B_au, B_ar, B_ad, A_lpf, B_lpf, C_lpf)


def sliding_dynamics(aug: AugmentedModel, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(21): x_a' = (I - B_au (S B_au)^-1 S)(A_a x_a + B_ar r_c); returns (A_s, B_s), shapes (5,5), (5,1)."""
    S = np.asarray(S, dtype=float).reshape(1, 5)
    Pi = np.eye(5) - aug.B_au @ S / (S @ aug.B_au).item()
    return Pi @ aug.A_a, Pi @ aug.B_ar


def sliding_tf(aug: AugmentedModel, S: np.ndarray) -> ct.StateSpace:
    """r_c -> x_c in the sliding mode (21), reduced to the surface sigma = 0 (4 states).

    (21) keeps sigma constant (S A_s = 0), so its zero eigenvalue is the uncontrollable sigma
    direction. On sigma = 0, x_lpf1 = -(S_0 e_i + S_1 x_c + S_2 xdot_c + S_4 x_lpf2)/S_3; the
    remaining coordinates [e_i, x_c, xdot_c, x_lpf2] give a minimal realisation.
    """
    S = np.asarray(S, dtype=float).reshape(5)
    A_s, B_s = sliding_dynamics(aug, S)
    keep = [0, 1, 2, 4]
    V = np.zeros((5, 4))
    V[keep, range(4)] = 1.0
    V[3, :] = -S[keep] / S[3]
    Cx = np.array([[0.0, 1.0, 0.0, 0.0, 0.0]])
    return ct.ss(A_s[keep] @ V, B_s[keep], Cx @ V, 0.0)


@dataclass(frozen=True)
class SMCDesign:
    """Sliding mode controller of Sec. 4.3 (Fig. 9) with the values the runtime needs.

    sigma = S x_a (19);  u_eq = ueq_x . x_a + ueq_r r_c (20), i.e. -(S B_au)^-1 (S A_a x_a + S B_ar r_c);
    u_sw = -k_sw1 sigma/(|sigma| + eps) - k_sw2 sigma (24) with the relay smoothed (Fig. 11);
    u_a = u_eq + u_sw (23);  u_c = C_lpf x_lpf (15).
    Discrete: x_lpf[n+1] = lpf_Phi x_lpf[n] + lpf_Gamma u_a[n] (exact ZOH of (15)),
    e_i[n+1] = e_i[n] + Ts (r_c[n] - x_c[n]) (forward Euler), u_c[n] = C_lpf x_lpf[n].

    bound_V is |(S B_au)^-1 S B_ad| d_c_max of (26). boundary_layer: the |sigma| below which
    k_sw1 |sigma|/(|sigma|+eps) + k_sw2 |sigma| < bound_V, i.e. where (26) is not guaranteed.
    poles_hz: the four poles of (21) on sigma = 0 (its fifth eigenvalue, 0, is sigma itself).
    sliding_den: 1/T(s) = sum sliding_den[i] s^i (ascending), T = r_c -> x_c in the sliding mode.
    """

    ts: float
    S: tuple[float, ...]
    SB_au: float
    SB_ad: float
    ueq_x: tuple[float, ...]
    ueq_r: float
    d_c_max_N: float
    bound_V: float
    k_sw1_V: float
    k_sw2: float
    eps: float
    boundary_layer: float
    layer_bandwidth_hz: float
    lpf_Phi: tuple[tuple[float, float], tuple[float, float]]
    lpf_Gamma: tuple[float, float]
    lpf_C: tuple[float, float]
    poles_hz: tuple[tuple[float, float], ...]
    sliding_den: tuple[float, ...]
    peak_db: float
    peak_hz: float
    unity_gain_hz: float
    bandwidth_hz: float


def switching_control(sigma: np.ndarray | float, k_sw1: float, k_sw2: float, eps: float = 0.0):
    """u_sw (24): -k_sw1 sgn(sigma) - k_sw2 sigma (V).

    With eps > 0 the relay is smoothed to the sigmoid sigma/(|sigma| + eps) (Fig. 11).
    """
    sigma = np.asarray(sigma, dtype=float)
    relay = np.sign(sigma) if eps == 0.0 else sigma / (np.abs(sigma) + eps)
    return -k_sw1 * relay - k_sw2 * sigma


def design_smc(model: PlantModel, params: DesignParams, ts: float, d_c_max_N: float) -> SMCDesign:
    """The SMC of Sec. 4.3 with the paper's S (22) and switching gains chosen to satisfy (26)."""
    aug = augmented_model(model, params)
    S = np.array(params.S, dtype=float).reshape(1, 5)
    SBu = (S @ aug.B_au).item()
    if SBu == 0.0:
        raise ValueError("S B_au = 0: the sliding surface (22) cannot be reached through u_a")
    SBd = (S @ aug.B_ad).item()
    ueq_x = -(S @ aug.A_a).reshape(-1) / SBu  # (20)
    ueq_r = -(S @ aug.B_ar).item() / SBu
    bound = abs(SBd / SBu) * abs(d_c_max_N)  # (26)
    # (24): relay k_sw1 above the bound; slope at sigma = 0 sets the in-layer decay rate of sigma:
    # sigma' = -(S B_au)(k_sw1/eps + k_sw2) sigma there, so the slope is 2 pi f / (S B_au).
    k_sw1 = params.smc_switch_margin * bound
    k_sw2 = TWO_PI * params.smc_reaching_hz / abs(SBu)
    slope = TWO_PI * params.smc_layer_bandwidth_hz / abs(SBu)
    if slope <= k_sw2:
        raise ValueError("smc_layer_bandwidth_hz must exceed smc_reaching_hz")
    eps = k_sw1 / (slope - k_sw2)
    # boundary layer: k_sw1 x/(x + eps) + k_sw2 x = bound, solved as a quadratic in x > 0
    bq = k_sw1 + k_sw2 * eps - bound
    layer = (-bq + math.sqrt(bq * bq + 4 * k_sw2 * bound * eps)) / (2 * k_sw2)
    # discrete LPF (15): exact ZOH of u_a
    lpf = ct.sample_system(ct.ss(aug.A_lpf, aug.B_lpf, aug.C_lpf, 0.0), ts, "zoh")
    T = sliding_tf(aug, S)
    A_r = np.asarray(T.A)
    den_desc = np.real(np.poly(np.linalg.eigvals(A_r)))
    dc = float(np.real(ct.dcgain(T)))
    if not math.isclose(dc, 1.0, rel_tol=1e-6):
        raise ValueError(f"sliding dynamics (21) have DC gain {dc}, expected 1 (integral action)")
    b0 = den_desc[-1] * dc  # all-pole (relative degree 4: r_c reaches x_c through four integrators)
    sliding_den = den_desc[::-1] / b0
    f = np.logspace(-1, 3, 20000)
    mag = np.abs(freq_response(ct.ss2tf(T), f))  # 4th order: the polynomial form is well conditioned
    i_pk = int(np.argmax(mag))
    below = np.nonzero(mag[i_pk:] < 1.0)[0]
    unity = float(f[i_pk + below[0]]) if below.size else math.nan
    return SMCDesign(
        ts=ts, S=_vec(S), SB_au=SBu, SB_ad=SBd, ueq_x=_vec(ueq_x), ueq_r=ueq_r, d_c_max_N=d_c_max_N,
        bound_V=bound, k_sw1_V=k_sw1, k_sw2=k_sw2, eps=eps, boundary_layer=layer,
        layer_bandwidth_hz=params.smc_layer_bandwidth_hz,
        lpf_Phi=_mat(lpf.A), lpf_Gamma=_vec(lpf.B), lpf_C=_vec(aug.C_lpf),  # type: ignore[arg-type]
        poles_hz=_poles_hz(np.linalg.eigvals(A_r)), sliding_den=_vec(sliding_den),
        peak_db=float(_db(mag[i_pk])), peak_hz=float(f[i_pk]), unity_gain_hz=unity,
        bandwidth_hz=float(ct.bandwidth(ct.ss2tf(T))) / TWO_PI,
    )


# --------------------------------------------------------------------------------------------
# Coarse feedforward: the shaping filter G_ffc (Sec. 4.4)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ShapingDesign:
    """G_ffc(s) = N(s) / (1 + s/w_f)^m, a proper approximate inverse of the sliding dynamics T(s).

    T(s) = 1/D(s) is all-pole (order 4). The exact inverse D(s) would need a 4th-order low-pass and
    a gain of ~1e7 at high frequency to stay proper with a small lag. Instead N(s) is D(s)(1+s/w_f)^m
    truncated after s^m, so that T(s) G_ffc(s) = 1 + O(s^(m+1)): x_c follows r_c's ramps,
    parabolas (and cubics for m = 3) without a steady lag. |G_ffc| at high frequency (``hf_gain``,
    ~1.6e3 for the defaults) is far below D(s)'s but not small: alpha x_f's quantisation reaches r_c
    amplified ~800x; the SMC's LPF (16) and its boundary layer keep that out of u_c.
    num_s/den_s descending powers of s; num_z/den_z the Tustin discretisation (no prewarp: the
    response matters below 20 Hz, 1000x below fs), input (1 - alpha) r + alpha x_f (m), output r_c (m).
    sos_z: the same as second-order sections (b0, b1, b2, 1, a1, a2), DC gain exactly 1; the runtime
    uses them, since the direct form's triple pole at z = 0.94 leaves a DC gain error of ~2e-9
    (0.2 nm at 0.1 m) from coefficient rounding, the sections ~1e-11.
    max_error_to_band: max |1 - T G_ffc| up to GFFC_CHECK_BAND_HZ; hf_gain: |G_ffc(j inf)|.
    """

    order: int
    pole_hz: float
    num_s: tuple[float, ...]
    den_s: tuple[float, ...]
    num_z: tuple[float, ...]
    den_z: tuple[float, ...]
    sos_z: tuple[tuple[float, ...], ...]
    band_hz: float
    max_error_to_band: float
    max_error_db_to_band: float
    max_phase_deg_to_band: float
    hf_gain: float


def shaping_tf(smc: SMCDesign, order: int = DesignParams.gffc_order,
               pole_hz: float = DesignParams.gffc_pole_hz) -> ct.TransferFunction:
    """G_ffc(s) of :class:`ShapingDesign` from the sliding dynamics' 1/T(s) = D(s)."""
    tau = 1.0 / (TWO_PI * pole_hz)
    D = np.array(smc.sliding_den)  # ascending
    F = np.polynomial.polynomial.polypow([1.0, tau], order)
    N = np.polynomial.polynomial.polymul(D, F)[: order + 1]
    return ct.tf(N[::-1].tolist(), F[::-1].tolist())


def design_shaping(smc: SMCDesign, params: DesignParams, ts: float) -> ShapingDesign:
    """G_ffc, its discretisation and how close r_c -> x_c times G_ffc is to 1 up to ~15 Hz."""
    G = shaping_tf(smc, params.gffc_order, params.gffc_pole_hz)
    num_s, den_s = _tf_coeffs(G)
    Gd = ct.sample_system(G, ts, "tustin")
    num_z, den_z = _tf_coeffs(Gd)
    z, p, k = sps.bilinear_zpk(np.roots(num_s), np.roots(den_s), num_s[0] / den_s[0], 1.0 / ts)
    sos = sps.zpk2sos(np.real_if_close(z), np.real_if_close(p), float(np.real(k)))
    for sec in sos:  # each section to DC gain 1 (all of G_ffc's gain sits at DC = 1)
        sec[:3] *= np.sum(sec[3:]) / np.sum(sec[:3])
    T = ct.tf([1.0], list(smc.sliding_den[::-1]))
    f = np.linspace(0.01, GFFC_CHECK_BAND_HZ, 500)
    TG = freq_response(T * G, f)
    return ShapingDesign(
        order=params.gffc_order, pole_hz=params.gffc_pole_hz, num_s=num_s, den_s=den_s, num_z=num_z,
        den_z=den_z,
        sos_z=_mat(sos), band_hz=GFFC_CHECK_BAND_HZ, max_error_to_band=float(np.max(np.abs(1 - TG))),
        max_error_db_to_band=float(np.max(np.abs(_db(TG)))),
        max_phase_deg_to_band=float(np.max(np.abs(np.angle(TG, deg=True)))),
        hf_gain=abs(num_s[0] / den_s[0]),
    )


# --------------------------------------------------------------------------------------------
# Benchmark: lead-lag on K_ac P_c (Sec. 4.5)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LeadLagDesign:
    """C_ll(s) = K (s + z_lead)(s + z_lag) / ((s + p_lead)(s + p_lag)), e_c (m) -> u_c (V), Sec. 4.5.

    Designed on K_ac P_c(s) = K_ac/(m_c s^2) for the crossover f_c = DesignParams.leadlag_crossover_hz:
    the lead's zero and pole sit at f_c/sqrt(r) and f_c sqrt(r) (maximum lead at f_c), the lag's zero
    a decade below f_c and its pole leadlag_lag_boost lower (static stiffness against friction);
    K makes |L(j 2 pi f_c)| = 1. Second order, as the paper states. Discretised by Tustin
    prewarped at f_c. zeros_hz/poles_hz are the (positive) corner frequencies.
    """

    gain: float
    zeros_hz: tuple[float, float]
    poles_hz: tuple[float, float]
    num_s: tuple[float, ...]
    den_s: tuple[float, ...]
    num_z: tuple[float, ...]
    den_z: tuple[float, ...]
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float  #: downward gain margin (the double integrator is conditionally stable)
    peak_sensitivity_db: float
    crossover_sampled_hz: float
    phase_margin_sampled_deg: float


def leadlag_tf(ll: LeadLagDesign) -> ct.TransferFunction:
    """C_ll(s) of ``ll`` as a python-control transfer function."""
    return ct.tf(list(ll.num_s), list(ll.den_s))


def design_leadlag(model: PlantModel, params: DesignParams, ts: float) -> LeadLagDesign:
    """The lead-lag benchmark (Sec. 4.5) on K_ac P_c(s) for a crossover of leadlag_crossover_hz."""
    fc = params.leadlag_crossover_hz
    wc = TWO_PI * fc
    r = math.sqrt(params.leadlag_lead_ratio)
    z_lead, p_lead = wc / r, wc * r
    z_lag = wc / params.leadlag_lag_zero_ratio
    p_lag = z_lag / params.leadlag_lag_boost
    s = ct.tf("s")
    shape = (s + z_lead) * (s + z_lag) / ((s + p_lead) * (s + p_lag))
    P = coarse_plant_tf(model)
    K = 1.0 / abs(freq_response(shape * P, fc)[0])
    C = K * shape
    m = _margins(C * P)
    num_s, den_s = _tf_coeffs(C)
    Cd = ct.sample_system(C, ts, "tustin", prewarp_frequency=wc)
    num_z, den_z = _tf_coeffs(Cd)
    md = _margins(Cd * ct.sample_system(P, ts, "zoh"))
    return LeadLagDesign(
        gain=K, zeros_hz=(z_lead / TWO_PI, z_lag / TWO_PI), poles_hz=(p_lead / TWO_PI, p_lag / TWO_PI),
        num_s=num_s, den_s=den_s, num_z=num_z, den_z=den_z,
        crossover_hz=m["crossover_hz"], phase_margin_deg=m["phase_margin_deg"],
        gain_margin_db=m["gain_margin_down_db"], peak_sensitivity_db=m["peak_sensitivity_db"],
        crossover_sampled_hz=md["crossover_hz"], phase_margin_sampled_deg=md["phase_margin_deg"],
    )


def leadlag_complementary_sensitivity(model: PlantModel, ll: LeadLagDesign) -> ct.TransferFunction:
    """T_ll = L/(1 + L), L = C_ll K_ac P_c: the benchmark's r_c -> x_c (Fig. 10, red dashed)."""
    return ct.feedback(leadlag_tf(ll) * coarse_plant_tf(model), 1)


# --------------------------------------------------------------------------------------------
# The whole design
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Design:
    """Everything the 20 kHz blocks need, plus the design's figures of merit (SI units).

    fs (Hz), ts = 1/fs (s); alpha: coarse reference blend (Sec. 4.4); u_f_max, u_c_max (V): the
    commands the rig can apply (fine amplifier range; coarse range and force limit F_max/K_ac).
    """

    model: PlantModel
    params: DesignParams
    fs: float
    ts: float
    alpha: float
    u_f_max: float
    u_c_max: float
    observability_det: float
    pid: PIDDesign
    kalman: KalmanDesign
    decoupling: DecouplingDesign
    smc: SMCDesign
    gffc: ShapingDesign
    leadlag: LeadLagDesign

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (JSON-safe: tuples become lists, inf becomes None)."""
        return _json_safe(dataclasses.asdict(self))


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def make_design(model: PlantModel | None = None, design: DesignParams | None = None,
                fs: float | None = None, rig: RigParams | None = None) -> Design:
    """The full design. Defaults: the nominal rig (models/dsa.xml), Table 1, the paper's Sec. 4.

    model: the controller's plant model (default ``PlantModel.from_rig(rig)``); design: the paper's
    design constants; fs: control rate in Hz (default rig.fs_hz); rig: supplies the coil lag, the
    friction bound d_c_max (= rig.friction.max_N) and the actuator limits. Cached per argument set.
    """
    return _make_design_cached(model, design, fs, rig)


@lru_cache(maxsize=16)
def _make_design_cached(model: PlantModel | None, design: DesignParams | None, fs: float | None,
                        rig: RigParams | None) -> Design:
    rig = rig or RigParams.default()
    model = model or PlantModel.from_rig(rig)
    params = design or DesignParams()
    fs = float(fs if fs is not None else rig.fs_hz)
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive number of Hz, got {fs!r}")
    for name in ("m_f", "m_c", "K_af", "K_ac"):
        if not getattr(model, name) > 0:
            raise ValueError(f"PlantModel.{name} must be > 0, got {getattr(model, name)!r}")
    if not 0.0 <= params.alpha <= 1.0:
        raise ValueError(f"DesignParams.alpha must be in [0, 1], got {params.alpha!r}")
    ts = 1.0 / fs
    smc = design_smc(model, params, ts, rig.friction.max_N)
    pid = design_pid(model, params, ts, rig.fine.tau_coil_s)
    kalman = design_kalman(model, params, ts)
    return Design(
        model=model, params=params, fs=fs, ts=ts, alpha=params.alpha,
        u_f_max=rig.fine.u_max_V,
        u_c_max=min(rig.coarse.u_max_V, rig.coarse.F_max_N / rig.coarse.K_ac_N_per_V),
        observability_det=observability_determinant(model),
        pid=pid,
        kalman=kalman,
        decoupling=design_decoupling(model, params, pid, kalman, ts),
        smc=smc,
        gffc=design_shaping(smc, params, ts),
        leadlag=design_leadlag(model, params, ts),
    )


def print_design(as_json: bool = False) -> None:
    """``dsa-mj design [--json]``: every design quantity of the nominal design."""
    d = make_design()
    if as_json:
        print(json.dumps(d.to_dict(), indent=2))
        return
    p, k, s, g, ll = d.pid, d.kalman, d.smc, d.gffc, d.leadlag
    m = d.model

    def row(name: str, value: str) -> None:
        print(f"  {name:<38s} {value}")

    def nums(v: Any) -> str:
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"

    print(f"dsa-mj controller design (fs = {d.fs:g} Hz, Ts = {d.ts:.3g} s)")
    print(f"plant model (Table 1): m_f = {m.m_f:.4g} kg, k = {m.k:g} N/m, c = {m.c:g} N s/m, "
          f"K_af = {m.K_af:g} N/V, m_c = {m.m_c:g} kg, K_ac = {m.K_ac:g} N/V")
    print("fine loop: tamed PID (12)")
    row("C(s) gain, zeros, pole", f"{p.gain:.4g} V/m, {nums(p.zeros_hz)} Hz, {p.pole_hz:g} Hz")
    row(f"discrete ({p.method}, prewarp {p.prewarp_hz:.1f} Hz) b", nums(p.b))
    row("discrete a", nums(p.a))
    row("crossover, phase margin (continuous)", f"{p.crossover_hz:.1f} Hz, {p.phase_margin_deg:.2f} deg")
    row("|S| at 40, 80 Hz (continuous)", f"{p.sensitivity_db_40hz:.1f} dB, {p.sensitivity_db_80hz:.1f} dB")
    row("peak |S| (continuous)", f"{p.peak_sensitivity_db:.2f} dB")
    row("sampled-data (ZOH + coil lag) crossover, PM",
        f"{p.crossover_sampled_hz:.1f} Hz, {p.phase_margin_sampled_deg:.2f} deg, "
        f"GM {p.gain_margin_sampled_db:.1f} dB")
    row("sampled-data PM without coil lag", f"{p.phase_margin_sampled_no_coil_deg:.2f} deg")
    row("sampled-data peak |S|", f"{p.peak_sensitivity_sampled_db:.2f} dB")
    print("observer: kalmd (8)-(11), current estimate x[n|n]")
    row("det U_o (10), k^2/m_f^2", f"{d.observability_det:.6g}, {(m.k / m.m_f) ** 2:.6g} 1/s^4")
    row("M (innovation gain)", nums(k.M))
    row("L = Ad M (predictor gain)", nums(k.L))
    row("Rd = n/Ts", f"{k.Rd:.4g} m^2")
    row("error poles (Hz, re+im)", ", ".join(f"{a:.1f}{b:+.1f}j" for a, b in k.error_poles_hz))
    row("steady-state std x_c, xdot_c (model)",
        f"{math.sqrt(k.P_current[2][2]):.3g} m, {math.sqrt(k.P_current[3][3]):.3g} m/s")
    dc = d.decoupling
    print(f"decoupling (Sec. 4.4): coupling-force estimate low-passed at {dc.lpf_hz:g} Hz "
          f"(pole {dc.pole:.6g})")
    row("fine loop as implemented: peak |S|",
        f"{dc.peak_sensitivity_db:.2f} dB at {dc.peak_sensitivity_hz:.0f} Hz")
    row("  |S| at 40, 80 Hz", f"{dc.sensitivity_db_40hz:.1f} dB, {dc.sensitivity_db_80hz:.1f} dB")
    row("  without the low-pass: peak |S|", f"{dc.peak_sensitivity_unfiltered_db:.2f} dB")
    print("coarse loop: SMC (17)-(26)")
    row("S (22)", nums(s.S))
    row("S B_au, S B_ad", f"{s.SB_au:.6g}, {s.SB_ad:.6g} 1/N")
    row("sliding poles (21) (Hz, re+im)", ", ".join(f"{a:.2f}{b:+.2f}j" for a, b in s.poles_hz))
    row("sliding r_c->x_c peak, 0 dB, -3 dB",
        f"{s.peak_db:.2f} dB at {s.peak_hz:.1f} Hz, {s.unity_gain_hz:.1f} Hz, {s.bandwidth_hz:.1f} Hz")
    row("bound (26) with d_c_max", f"{s.bound_V:.4f} V with {s.d_c_max_N:g} N")
    row("k_sw1, k_sw2, eps (sigmoid)", f"{s.k_sw1_V:.4g} V, {s.k_sw2:.4g} V, {s.eps:.4g}")
    row("boundary layer |sigma| <", f"{s.boundary_layer:.4g} (in-layer rate {s.layer_bandwidth_hz:g} Hz)")
    row("u_eq (20) gains on x_a, r_c", f"{nums(s.ueq_x)}, {s.ueq_r:.6g}")
    row("LPF ZOH Phi, Gamma", f"{nums(sum(s.lpf_Phi, ()))}, {nums(s.lpf_Gamma)}")
    print(f"coarse shaping filter G_ffc (order {g.order}, poles {g.pole_hz:g} Hz)")
    row("G_ffc(s) num, den", f"{nums(g.num_s)}, {nums(g.den_s)}")
    row("G_ffc(z) num, den (Tustin)", f"{nums(g.num_z)}, {nums(g.den_z)}")
    row(f"max |1 - T G_ffc| to {g.band_hz:g} Hz",
        f"{g.max_error_to_band:.4f} ({g.max_error_db_to_band:.3f} dB, {g.max_phase_deg_to_band:.2f} deg)")
    row("|G_ffc| at high frequency", f"{g.hf_gain:.4g}")
    print("benchmark: lead-lag (Sec. 4.5)")
    row("gain, zeros, poles", f"{ll.gain:.4g} V/m, {nums(ll.zeros_hz)} Hz, {nums(ll.poles_hz)} Hz")
    row("discrete num, den (Tustin)", f"{nums(ll.num_z)}, {nums(ll.den_z)}")
    row("crossover, phase margin", f"{ll.crossover_hz:.2f} Hz, {ll.phase_margin_deg:.2f} deg")
    row("sampled-data crossover, PM",
        f"{ll.crossover_sampled_hz:.2f} Hz, {ll.phase_margin_sampled_deg:.2f} deg")
    print(f"reference blend alpha = {d.alpha:g}; limits u_f <= {d.u_f_max:g} V, u_c <= {d.u_c_max:.4g} V")


__all__ = [
    "AugmentedModel",
    "DecouplingDesign",
    "Design",
    "KalmanDesign",
    "LeadLagDesign",
    "PIDDesign",
    "SMCDesign",
    "ShapingDesign",
    "augmented_model",
    "coarse_plant_tf",
    "decoupling_pole",
    "design_decoupling",
    "design_kalman",
    "design_leadlag",
    "design_pid",
    "design_shaping",
    "design_smc",
    "dsa_state_space",
    "fine_plant_tf",
    "freq_response",
    "implemented_fine_controller",
    "implemented_fine_sensitivity",
    "kalman_gain_filterpy",
    "leadlag_complementary_sensitivity",
    "leadlag_tf",
    "make_design",
    "observability_determinant",
    "pid_discrete_tf",
    "print_design",
    "shaping_tf",
    "sliding_dynamics",
    "sliding_tf",
    "switching_control",
    "tamed_pid_tf",
    "van_loan",
]
