"""Coarse loop: sliding mode control (13)-(26): augmented model, sliding surface and dynamics,
equivalent control, the switching-gain bound (26) and the smoothed switching law (24)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from dsa_mj.design.failure import DesignError
from dsa_mj.design.lti import TWO_PI, as_matrix, as_vector, db, freq_response, poles_in_hz
from dsa_mj.design.params import DesignParams, NominalModel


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


def augmented_model(model: NominalModel, params: DesignParams) -> AugmentedModel:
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


def design_smc(model: NominalModel, params: DesignParams, ts: float, d_c_max_N: float) -> SMCDesign:
    """The SMC of Sec. 4.3 with the paper's S (22) and switching gains chosen to satisfy (26)."""
    aug = augmented_model(model, params)
    S = np.array(params.S, dtype=float).reshape(1, 5)
    SBu = (S @ aug.B_au).item()
    if SBu == 0.0:
        raise DesignError("S B_au = 0: the sliding surface (22) cannot be reached through u_a")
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
        raise DesignError("smc_layer_bandwidth_hz must exceed smc_reaching_hz")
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
        raise DesignError(f"sliding dynamics (21) have DC gain {dc}, expected 1 (integral action)")
    b0 = den_desc[-1] * dc  # all-pole (relative degree 4: r_c reaches x_c through four integrators)
    sliding_den = den_desc[::-1] / b0
    f = np.logspace(-1, 3, 20000)
    mag = np.abs(freq_response(ct.ss2tf(T), f))  # 4th order: the polynomial form is well conditioned
    i_pk = int(np.argmax(mag))
    below = np.nonzero(mag[i_pk:] < 1.0)[0]
    unity = float(f[i_pk + below[0]]) if below.size else math.nan
    return SMCDesign(
        ts=ts, S=as_vector(S), SB_au=SBu, SB_ad=SBd, ueq_x=as_vector(ueq_x), ueq_r=ueq_r, d_c_max_N=d_c_max_N,
        bound_V=bound, k_sw1_V=k_sw1, k_sw2=k_sw2, eps=eps, boundary_layer=layer,
        layer_bandwidth_hz=params.smc_layer_bandwidth_hz,
        lpf_Phi=as_matrix(lpf.A), lpf_Gamma=as_vector(lpf.B), lpf_C=as_vector(aug.C_lpf),  # type: ignore[arg-type]
        poles_hz=poles_in_hz(np.linalg.eigvals(A_r)), sliding_den=as_vector(sliding_den),
        peak_db=float(db(mag[i_pk])), peak_hz=float(f[i_pk]), unity_gain_hz=unity,
        bandwidth_hz=float(ct.bandwidth(ct.ss2tf(T))) / TWO_PI,
    )
