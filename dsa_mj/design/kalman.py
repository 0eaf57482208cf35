"""Observer: the steady-state Kalman filter of MATLAB ``kalmd`` for (8)-(9) with the noise (11)."""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla

from dsa_mj.design.failure import DesignError
from dsa_mj.design.lti import as_matrix, as_vector, dsa_state_space, observability_determinant, poles_in_hz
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


def _no_filter(model: NominalModel, why: str) -> str:
    """Why no Kalman filter exists, in one line (the DARE failed: the model is not detectable)."""
    det = observability_determinant(model)
    return (f"the Kalman filter (11) has no steady state ({why.rstrip('.')}): x_c reaches the measured x_f "
            f"only through the fine stage's stiffness k, and the observability determinant (10) is "
            f"k^2/m_f^2 = {det:.3g} 1/s^4")


def design_kalman(model: NominalModel, params: DesignParams, ts: float) -> KalmanDesign:
    """kalmd for (8)-(9), (11) at sampling period ts (s)."""
    A, B, C = dsa_state_space(model)
    Q = np.diag([params.kalman_q1_V2, params.kalman_q2_V2])
    Ad, Qd = van_loan(A, B, Q, ts)
    sysd = ct.sample_system(ct.ss(A, B, C, 0), ts, "zoh")
    Bd = np.asarray(sysd.B)
    Rd = params.kalman_n_m2 / ts
    try:
        P = sla.solve_discrete_are(Ad.T, C.T, Qd, np.array([[Rd]]))
    except (np.linalg.LinAlgError, ValueError) as e:  # no stabilising solution (or NaN on the way to it)
        raise DesignError(_no_filter(model, str(e))) from None
    P = _polish_riccati(P, Ad, C, Qd, Rd)
    if not np.all(np.isfinite(P)):
        raise DesignError(_no_filter(model, "the Riccati recursion diverged"))
    M = (P @ C.T).reshape(-1) / ((C @ P @ C.T).item() + Rd)
    IMC = np.eye(4) - np.outer(M, C)
    z = np.linalg.eigvals(IMC @ Ad).astype(complex)
    return KalmanDesign(
        ts=ts, Ad=as_matrix(Ad), Bd=as_matrix(Bd), C=as_vector(C), Qd=as_matrix(Qd), Rd=float(Rd),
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
