"""The fine loop as implemented: the PID with the Kalman-based decoupling (Sec. 4.4).

The runtime's fine part as one discrete state space (:func:`implemented_fine_controller`) and the
sensitivity of the loop it makes with the sampled plant (ZOH + coil lag + command delay), with and without the
low-pass on the estimated coupling force (:class:`DecouplingDesign`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from dsa_mj.design.failure import DesignError
from dsa_mj.design.kalman import KalmanDesign
from dsa_mj.design.lti import TWO_PI, db, fine_plant_sampled, freq_response
from dsa_mj.design.params import DesignParams, NominalModel
from dsa_mj.design.pid import SENSITIVITY_CHECK_HZ, PIDDesign, pid_discrete_tf


def decoupling_pole(lpf_hz: float | None, ts: float) -> float:
    """a of the one-pole low-pass q[n] = a q[n-1] + (1 - a) s[n] (a = e^{-2 pi f Ts}; 0 = no filter)."""
    return 0.0 if not lpf_hz else math.exp(-TWO_PI * lpf_hz * ts)


def implemented_fine_controller(model: NominalModel, pid: PIDDesign, kd: KalmanDesign, lpf_hz: float | None,
                                ts: float) -> ct.StateSpace:
    """y[n] -> u_f[n] of the runtime's fine part with r = 0 and u_c = 0, as a discrete state space.

        x[n|n] = (I - M C)(Ad x[n-1|n-1] + B0 [u_f[n-1], 0] + B1 [u_f[n-2], 0]) + M y[n]   Kalman filter
        s[n]   = -(k xhat_c[n|n] + c xhatdot_c[n|n])                              coupling force (6)
        q[n]   = a q[n-1] + (1 - a) s[n]                                          decoupling low-pass
        u_f[n] = C_PID(z) (-y[n]) + q[n] / K_af                                   (12) + decoupling
    States [x[n-1|n-1] (4), u_f[n-1], q[n-1], PID (2)], and u_f[n-2] last when the Kalman model has
    the command delay (kd.delay_s > 0: B1 != 0). The loop seen at x_f is L = -K P.
    """
    Ad, B0, B1 = np.array(kd.Ad), np.array(kd.B0), np.array(kd.B1)
    M, C = np.array(kd.M).reshape(4, 1), np.array(kd.C).reshape(1, 4)
    IMC = np.eye(4) - M @ C
    F, G, H = IMC @ Ad, IMC @ B0[:, [0]], IMC @ B1[:, [0]]
    pss = ct.ss(pid_discrete_tf(pid, ts))
    Ap, Bp, Cp, Dp = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (pss.A, pss.B, pss.C, pss.D))
    npid = Ap.shape[0]
    a = decoupling_pole(lpf_hz, ts)
    dec = np.array([[0.0, 0.0, -model.k, -model.c]])  # s = dec x[n|n]
    delayed = kd.delay_s > 0.0
    n = 6 + npid + delayed
    i2 = 6 + npid  # u_f[n-2]'s slot, if delayed
    # s[n] = sx xprev + su uprev (+ su2 uprev2) + sy y
    sx, su, su2, sy = dec @ F, (dec @ G).item(), (dec @ H).item(), (dec @ M).item()
    Cc = np.zeros((1, n))
    Cc[0, :4] = (1 - a) * sx / model.K_af
    Cc[0, 4] = (1 - a) * su / model.K_af
    Cc[0, 5] = a / model.K_af
    Cc[0, 6:6 + npid] = Cp
    Dc = np.array([[(1 - a) * sy / model.K_af - Dp.item()]])
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:4, :4], A[:4, [4]], B[:4] = F, G, M
    A[5, :4], A[5, 4], A[5, 5], B[5, 0] = (1 - a) * sx[0], (1 - a) * su, a, (1 - a) * sy
    A[6:6 + npid, 6:6 + npid], B[6:6 + npid] = Ap, -Bp
    if delayed:
        Cc[0, i2] = (1 - a) * su2 / model.K_af
        A[:4, [i2]] = H
        A[5, i2] = (1 - a) * su2
        A[i2, 4] = 1.0  # u_f[n-2] <- u_f[n-1]
    A[4], B[4] = Cc[0], Dc[0]
    return ct.ss(A, B, Cc, Dc, ts)


@dataclass(frozen=True)
class DecouplingDesign:
    """The decoupling of Sec. 4.4 and the fine loop it makes with the PID (sampled data).

    Runtime: u_f = u_pid + (m_f r'' + q)/K_af, q = LPF[k (r - xhat_c) + c (r' - xhat_c')], i.e. the
    fine feedforward (m_f r'' + c r' + k r)/K_af plus the decoupling -(k xhat_c + c xhatdot_c)/K_af,
    with the estimated coupling force low-passed (lpf_hz; pole a). The loop seen at x_f
    (:func:`implemented_fine_controller` with the ZOH plant and coil lag) has peak |S| and |S| at
    40/80 Hz below; *_unfiltered the same for the literal structure (no low-pass), for comparison
    (inf if that loop is unstable: a comparison, not the loop that runs).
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


def implemented_fine_sensitivity(model: NominalModel, pid: PIDDesign, kd: KalmanDesign, lpf_hz: float | None,
                                 ts: float) -> ct.StateSpace:
    """S = y/d for an output disturbance d on x_f, fine loop as implemented (ZOH plant + coil lag, with
    the command delay d = kd.delay_s, which the Kalman model and the rig share)."""
    K = implemented_fine_controller(model, pid, kd, lpf_hz, ts)
    P = fine_plant_sampled(model, ts, pid.tau_coil_s, kd.delay_s)
    return ct.feedback(1, -K * P)


def design_decoupling(model: NominalModel, params: DesignParams, pid: PIDDesign, kd: KalmanDesign,
                      ts: float) -> DecouplingDesign:
    """Peak and low-frequency sensitivity of the implemented fine loop, with and without the low-pass."""
    f = np.logspace(0, math.log10(0.499 / ts), 1500)
    out = {}
    for tag, lpf in (("", params.decoupling_lpf_hz), ("_unfiltered", None)):
        S = implemented_fine_sensitivity(model, pid, kd, lpf, ts)
        pole = float(np.max(np.abs(ct.poles(S))))
        if pole >= 1.0 and not tag:
            raise DesignError(f"the fine loop with the decoupling (PID (12) + Sec. 4.4, sampled, with the "
                              f"coil lag) is unstable: a closed-loop pole at |z| = {pole:.4g}")
        if pole >= 1.0:  # the literal structure, a comparison only: no finite sensitivity to report
            out.update({f"peak_sensitivity{tag}_db": math.inf,
                        **{f"sensitivity{tag}_db_{fc:.0f}hz": math.inf for fc in SENSITIVITY_CHECK_HZ}})
            continue
        mag = np.abs(freq_response(S, f))
        i = int(np.argmax(mag))
        out[f"peak_sensitivity{tag}_db"] = float(db(mag[i]))
        if not tag:
            out["peak_sensitivity_hz"] = float(f[i])
        for fc in SENSITIVITY_CHECK_HZ:
            out[f"sensitivity{tag}_db_{fc:.0f}hz"] = float(db(freq_response(S, fc))[0])
    lpf_hz = params.decoupling_lpf_hz
    return DecouplingDesign(lpf_hz=lpf_hz, pole=decoupling_pole(lpf_hz, ts), **out)
