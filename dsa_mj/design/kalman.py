"""Observer: the steady-state Kalman filter of MATLAB ``kalmd`` for (8)-(9) with the noise (11), on the
plant behind the DAC's hold with the command delay d (the timing contract, dsa_mj/rig.py)."""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla

from dsa_mj.design.failure import DesignError
from dsa_mj.design.lti import (
    as_matrix,
    as_vector,
    dsa_state_space,
    observability_determinant,
    poles_in_hz,
    zoh_with_delay,
)
from dsa_mj.design.params import DesignParams, NominalModel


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
    noise v on y = x_f (E[v^2] = n, m^2), discretised with a zero-order hold on u that switches
    d = delay_s after each sample (u[n] applied at n Ts + d; :func:`~dsa_mj.design.lti.zoh_with_delay`):
        x[n+1] = Ad x[n] + B0 u[n] + B1 u[n-1] + w_d[n],  E[w_d w_d^T] = Qd (Van Loan),
        y[n] = C x[n] + v[n],  Rd = n/Ts;
    Bd = B0 + B1 is the hold without the delay (d = 0: B0 = Bd, B1 = 0). P (predicted covariance)
    solves the discrete Riccati equation of the model augmented with u[n-1] (known exactly: its
    covariance is zero, so P and M are those of (Ad, C, Qd, Rd), whatever d); M = P C^T (C P C^T + Rd)^-1.

    The runtime uses the *current* estimate (measurement at tick n is in the control at tick n):
        x[n|n]   = x[n|n-1] + M (y[n] - C x[n|n-1])
        x[n+1|n] = Ad x[n|n] + B0 u[n] + B1 u[n-1]
    L = Ad M is the gain of the equivalent one-step predictor (kalmd's L). P_current = (I - M C) P.
    error_poles_hz: eigenvalues of (I - M C) Ad mapped to s = ln(z)/Ts, in Hz (real, imag) (the
    u[n-1] part of the augmented error is zero).
    """

    ts: float
    delay_s: float
    Ad: tuple[tuple[float, ...], ...]
    Bd: tuple[tuple[float, ...], ...]
    B0: tuple[tuple[float, ...], ...]
    B1: tuple[tuple[float, ...], ...]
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
        if M_old is not None and np.all(np.abs(M - M_old) <= rtol * np.abs(M_old)):  # 0 stays 0 (u[n-1])
            break
        M_old = M
    return P


def _no_filter(model: NominalModel, why: str) -> str:
    """Why no Kalman filter exists, in one line (the DARE failed: the model is not detectable)."""
    det = observability_determinant(model)
    return (f"the Kalman filter (11) has no steady state ({why.rstrip('.')}): x_c reaches the measured x_f "
            f"only through the fine stage's stiffness k, and the observability determinant (10) is "
            f"k^2/m_f^2 = {det:.3g} 1/s^4")


def augmented_with_delay(Ad: np.ndarray, B0: np.ndarray, B1: np.ndarray, C: np.ndarray, Qd: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_a, B_a, C_a, Q_a) of the delayed model with the state [x[n]; u[n-1]]:
    [x; u_prev][n+1] = [[Ad, B1], [0, 0]] [x; u_prev][n] + [B0; I] u[n], y = [C 0] [x; u_prev],
    process noise on x only (Q_a = diag(Qd, 0))."""
    n, m = B0.shape
    A_a = np.zeros((n + m, n + m))
    A_a[:n, :n], A_a[:n, n:] = Ad, B1
    B_a = np.vstack([B0, np.eye(m)])
    C_a = np.hstack([C, np.zeros((C.shape[0], m))])
    Q_a = np.zeros((n + m, n + m))
    Q_a[:n, :n] = Qd
    return A_a, B_a, C_a, Q_a


def _riccati(model: NominalModel, A: np.ndarray, C: np.ndarray, Q: np.ndarray, Rd: float) -> np.ndarray:
    """The predicted covariance of the steady-state filter on (A, C, Q, Rd), polished."""
    try:
        P = sla.solve_discrete_are(A.T, C.T, Q, np.array([[Rd]]))
    except (np.linalg.LinAlgError, ValueError) as e:  # no stabilising solution (or NaN on the way to it)
        raise DesignError(_no_filter(model, str(e))) from None
    P = _polish_riccati(P, A, C, Q, Rd)
    if not np.all(np.isfinite(P)):
        raise DesignError(_no_filter(model, "the Riccati recursion diverged"))
    return P


def design_kalman(model: NominalModel, params: DesignParams, ts: float, delay_s: float = 0.0) -> KalmanDesign:
    """kalmd for (8)-(9), (11) at sampling period ts (s), each command applied delay_s (s) after y."""
    A, B, C = dsa_state_space(model)
    Q = np.diag([params.kalman_q1_V2, params.kalman_q2_V2])
    Ad, Qd = van_loan(A, B, Q, ts)
    sysd = ct.sample_system(ct.ss(A, B, C, 0), ts, "zoh")
    Bd = np.asarray(sysd.B)
    Rd = params.kalman_n_m2 / ts
    if delay_s == 0.0:
        B0, B1 = Bd, np.zeros_like(Bd)
        P = _riccati(model, Ad, C, Qd, Rd)
    else:
        _, B0, B1 = zoh_with_delay(A, B, ts, delay_s)
        A_a, _, C_a, Q_a = augmented_with_delay(Ad, B0, B1, C, Qd)
        P_a = _riccati(model, A_a, C_a, Q_a, Rd)
        P = P_a[:4, :4]  # the u[n-1] rows are zero: it is known
    M = (P @ C.T).reshape(-1) / ((C @ P @ C.T).item() + Rd)
    IMC = np.eye(4) - np.outer(M, C)
    z = np.linalg.eigvals(IMC @ Ad).astype(complex)
    return KalmanDesign(
        ts=ts, delay_s=delay_s, Ad=as_matrix(Ad), Bd=as_matrix(Bd), B0=as_matrix(B0), B1=as_matrix(B1),
        C=as_vector(C), Qd=as_matrix(Qd), Rd=float(Rd),
        P=as_matrix(P), P_current=as_matrix(IMC @ P), M=as_vector(M), L=as_vector(Ad @ M),
        error_poles_hz=poles_in_hz(np.log(z) / ts),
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
