"""The controllers of Fig. 12 as one compiled difference equation per tick (numba).

The blocks of :mod:`dsa_mj.control` (kalman, pid, shaping, smc, leadlag) fused into one step:
``coefficients(design, sliding_mode)`` folds a Design into a float array (layout
:class:`CtrlCoef`), ``initial_state(coef, x_f0)`` is the rest state (layout :class:`CtrlState`),
and the jitted ``step(coef, state, x_f, r, r_d, r_dd) -> (status, u_f, u_c)`` advances one tick
(status :class:`~dsa_mj.control.kernel.CtrlStatus`: the interface of every compiled controller,
dsa_mj/control/kernel.py). The same kernel serves the per-tick Python controllers of
dsa_mj/control/dsa.py (through numba's dispatcher, ~1 us a call) and the compiled closed loop of
dsa_mj/loop/compiled.py (called inline); :mod:`dsa_mj.control.reference` composes the blocks
readably and tests check that both agree tick by tick. ``CtrlCoef.describe(coef)`` prints an
array slot by slot (:mod:`dsa_mj.kernels.slots`).

Units: the state holds m, m/s and V; the coefficients are the discrete-time gains of the design.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from dsa_mj.control.kernel import STEP_SIGNATURE, CtrlStatus
from dsa_mj.kernels.cache import flush_if_stale
from dsa_mj.kernels.slots import Slots

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import Design


class CtrlCoef(Slots):
    """``coef``: every gain of Fig. 12(a) / (b) (:func:`coefficients`); a, b of IIR sections are
    divided by a0; "(2x2)" entries are row, column."""

    FF_M = "fine feedforward m_f / K_af, V s^2/m"
    FF_C = "fine feedforward c / K_af, V s/m"
    FF_K = "fine feedforward k / K_af, V/m"
    DEC_A = "decoupling low-pass pole a"
    DEC_K = "decoupling (1 - a) k / K_af, V/m"
    DEC_C = "decoupling (1 - a) c / K_af, V s/m"
    FF_COARSE = "coarse feedforward m_c / K_ac (benchmark), V s^2/m"
    U_F_MAX = "fine command limit, V"
    U_C_MAX = "coarse command limit, V"
    ALPHA = "blend alpha of r_c = G_ffc((1 - alpha) r + alpha x_f)"
    BETA = "1 - alpha"
    KF_A00 = "Kalman Az (relative coordinates) d <- d"
    KF_A01 = "Kalman Az d <- dv"
    KF_A10 = "Kalman Az dv <- d"
    KF_A11 = "Kalman Az dv <- dv"
    KF_A22 = "Kalman Az x_c <- x_c"
    KF_A23 = "Kalman Az x_c <- v_c"
    KF_A33 = "Kalman Az v_c <- v_c"
    KF_B00 = "Kalman B0z (u[n-1]'s share of the last tick) d <- u_f"
    KF_B01 = "Kalman B0z d <- u_c"
    KF_B10 = "Kalman B0z dv <- u_f"
    KF_B11 = "Kalman B0z dv <- u_c"
    KF_B21 = "Kalman B0z x_c <- u_c"
    KF_B31 = "Kalman B0z v_c <- u_c"
    KF_D00 = "Kalman B1z (the command delay: u[n-2]'s share of the last tick) d <- u_f"
    KF_D01 = "Kalman B1z d <- u_c"
    KF_D10 = "Kalman B1z dv <- u_f"
    KF_D11 = "Kalman B1z dv <- u_c"
    KF_D21 = "Kalman B1z x_c <- u_c"
    KF_D31 = "Kalman B1z v_c <- u_c"
    KF_M0 = "Kalman gain Mz, d"
    KF_M1 = "Kalman gain Mz, dv"
    KF_M2 = "Kalman gain Mz, x_c"
    KF_M3 = "Kalman gain Mz, v_c"
    PID_B0 = "tamed PID (12) b0"
    PID_B1 = "tamed PID b1"
    PID_B2 = "tamed PID b2"
    PID_A1 = "tamed PID a1"
    PID_A2 = "tamed PID a2"
    GFFC1_B0 = "G_ffc first section b0"
    GFFC1_B1 = "G_ffc first section b1"
    GFFC1_B2 = "G_ffc first section b2"
    GFFC1_A1 = "G_ffc first section a1"
    GFFC1_A2 = "G_ffc first section a2"
    GFFC2_B0 = "G_ffc second section b0 (identity if order <= 2)"
    GFFC2_B1 = "G_ffc second section b1"
    GFFC2_B2 = "G_ffc second section b2"
    GFFC2_A1 = "G_ffc second section a1"
    GFFC2_A2 = "G_ffc second section a2"
    SMC_S0 = "sliding surface (19) S, e_i"
    SMC_S1 = "sliding surface S, xhat_c"
    SMC_S2 = "sliding surface S, xhatdot_c"
    SMC_S3 = "sliding surface S, x_lpf1"
    SMC_S4 = "sliding surface S, x_lpf2"
    SMC_Q2 = "u_eq (20) gain on xhatdot_c"
    SMC_Q3 = "u_eq gain on x_lpf1"
    SMC_Q4 = "u_eq gain on x_lpf2"
    SMC_QR = "u_eq gain on r_c - xhat_c"
    SMC_K_SW1 = "switching gain k_sw1 (23), V"
    SMC_K_SW2 = "linear switching gain k_sw2 (24)"
    SMC_EPS = "boundary layer eps of the smoothed sign"
    LPF_PHI11 = "SMC low-pass (15) Phi (2x2) 1,1"
    LPF_PHI12 = "SMC low-pass Phi 1,2"
    LPF_PHI21 = "SMC low-pass Phi 2,1"
    LPF_PHI22 = "SMC low-pass Phi 2,2"
    LPF_GAMMA1 = "SMC low-pass Gamma 1"
    LPF_GAMMA2 = "SMC low-pass Gamma 2"
    LPF_C1 = "SMC low-pass output C 1"
    LPF_C2 = "SMC low-pass output C 2"
    SMC_TS = "integration step Ts of e_i, s"
    LL_B0 = "lead-lag (benchmark) b0"
    LL_B1 = "lead-lag b1"
    LL_B2 = "lead-lag b2"
    LL_A1 = "lead-lag a1"
    LL_A2 = "lead-lag a2"
    SLIDING = "1: Fig. 12(a) (SMC); 0: Fig. 12(b) (lead-lag)"


class CtrlState(Slots):
    """``state``: Kalman z[n|n] = [d, dv, x_c, v_c] with d = x_f - x_c, dv = xdot_f - xdot_c;
    u[n-1], u[n-2] (the command delay: both act on the tick the prediction spans); the filters'
    states (transposed direct form II); then the signals kept for recording."""

    N_STEPS = "steps since reset"
    KF_D = "Kalman d = x_f - x_c, m"
    KF_DV = "Kalman dv = xdot_f - xdot_c, m/s"
    KF_XC = "Kalman xhat_c, m"
    KF_VC = "Kalman xhatdot_c, m/s"
    U_F_PREV = "u_f[n-1] applied, V"
    U_C_PREV = "u_c[n-1] applied, V"
    U_F_PREV2 = "u_f[n-2], V (the DAC holds it for the first d of tick n-1)"
    U_C_PREV2 = "u_c[n-2], V"
    PID_S1 = "tamed PID state 1"
    PID_S2 = "tamed PID state 2"
    DEC_F = "decoupling low-pass output, V"
    GFFC1_S1 = "G_ffc first section state 1"
    GFFC1_S2 = "G_ffc first section state 2"
    GFFC2_S1 = "G_ffc second section state 1"
    GFFC2_S2 = "G_ffc second section state 2"
    SMC_E_I = "SMC integral of r_c - xhat_c, m s"
    LPF_X1 = "SMC low-pass state x_lpf1"
    LPF_X2 = "SMC low-pass state x_lpf2"
    LL_S1 = "lead-lag state 1"
    LL_S2 = "lead-lag state 2"
    R_C = "coarse reference r_c, m (recorded)"
    SIGMA = "sliding variable (19) (recorded)"
    U_FF = "fine feedforward, V (recorded)"
    U_PID = "tamed PID output, V (recorded)"
    U_DEC = "decoupling, V (recorded)"


def relative_kalman(design: Design) -> tuple[list[list[float]], list[list[float]], list[list[float]],
                                             list[float]]:
    """(Az, B0z, B1z, Mz) = (T Ad T^-1, T B0, T B1, T M) for z = T x = [x_f - x_c, xdot_f - xdot_c, x_c,
    xdot_c]: z[n|n-1] = Az z[n-1|n-1] + B0z u[n-1] + B1z u[n-2] (B1 = 0 without the command delay).

    (8) splits into the fine oscillator (d, dv) driven by u_f and u_c and the coarse double
    integrator (x_c, xdot_c) driven by u_c, so T Ad T^-1 is block diagonal (11 products instead of
    24). Checks that the entries which that structure makes zero are zero to rounding, and zeroes
    them: Az is block diagonal, u_f does not reach (x_c, xdot_c) (in B0z nor B1z), and xdot_c does
    not depend on x_c.
    """
    kd = design.kalman
    if tuple(kd.C) != (1.0, 0.0, 0.0, 0.0):
        raise ValueError(f"the fused Kalman filter expects y = x_f (C = [1 0 0 0]), got C = {kd.C}")
    T = [[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, -1.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    Ti = [[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]

    def mul(X: list, Y: list) -> list:
        return [[math.fsum(X[i][k] * Y[k][j] for k in range(len(Y))) for j in range(len(Y[0]))]
                for i in range(len(X))]

    Az = mul(mul(T, [list(r) for r in kd.Ad]), Ti)
    B0z = mul(T, [list(r) for r in kd.B0])
    B1z = mul(T, [list(r) for r in kd.B1])
    Mz = [row[0] for row in mul(T, [[v] for v in kd.M])]
    zeros = [(Az, i, j) for i in range(4) for j in range(4) if (i < 2) != (j < 2)]
    zeros += [(Az, 3, 2), (B0z, 2, 0), (B0z, 3, 0), (B1z, 2, 0), (B1z, 3, 0)]
    for X, i, j in zeros:
        scale = max(abs(v) for row in X for v in row)
        if abs(X[i][j]) > 1e-12 * scale:
            raise ValueError(f"Kalman model is not of the form (8): entry ({i},{j}) = {X[i][j]!r}")
        X[i][j] = 0.0
    return Az, B0z, B1z, Mz


def coefficients(design: Design, sliding_mode: bool) -> np.ndarray:
    """Every gain of Fig. 12(a) (``sliding_mode``) or Fig. 12(b) in one array (:class:`CtrlCoef`)."""
    c = np.zeros(len(CtrlCoef))
    m = design.model
    # K_af^-1 folded in
    c[CtrlCoef.FF_M], c[CtrlCoef.FF_C], c[CtrlCoef.FF_K] = m.m_f / m.K_af, m.c / m.K_af, m.k / m.K_af
    a_dec = design.decoupling.pole  # one-pole low-pass of the estimated coupling force
    c[CtrlCoef.DEC_A] = a_dec
    c[CtrlCoef.DEC_K], c[CtrlCoef.DEC_C] = (1.0 - a_dec) * c[CtrlCoef.FF_K], (1.0 - a_dec) * c[CtrlCoef.FF_C]
    c[CtrlCoef.FF_COARSE] = m.m_c / m.K_ac
    c[CtrlCoef.U_F_MAX], c[CtrlCoef.U_C_MAX] = design.u_f_max, design.u_c_max
    c[CtrlCoef.ALPHA], c[CtrlCoef.BETA] = design.alpha, 1.0 - design.alpha
    Az, Bz, B1z, Mz = relative_kalman(design)
    for slot, (i, j) in ((CtrlCoef.KF_A00, (0, 0)), (CtrlCoef.KF_A01, (0, 1)), (CtrlCoef.KF_A10, (1, 0)),
                         (CtrlCoef.KF_A11, (1, 1)), (CtrlCoef.KF_A22, (2, 2)), (CtrlCoef.KF_A23, (2, 3)),
                         (CtrlCoef.KF_A33, (3, 3))):
        c[slot] = Az[i][j]
    for slot, (i, j) in ((CtrlCoef.KF_B00, (0, 0)), (CtrlCoef.KF_B01, (0, 1)), (CtrlCoef.KF_B10, (1, 0)),
                         (CtrlCoef.KF_B11, (1, 1)), (CtrlCoef.KF_B21, (2, 1)), (CtrlCoef.KF_B31, (3, 1))):
        c[slot] = Bz[i][j]
    for slot, (i, j) in ((CtrlCoef.KF_D00, (0, 0)), (CtrlCoef.KF_D01, (0, 1)), (CtrlCoef.KF_D10, (1, 0)),
                         (CtrlCoef.KF_D11, (1, 1)), (CtrlCoef.KF_D21, (2, 1)), (CtrlCoef.KF_D31, (3, 1))):
        c[slot] = B1z[i][j]
    c[CtrlCoef.KF_M0:CtrlCoef.KF_M3 + 1] = Mz
    # tamed PID (12), Tustin, transposed direct form II
    a0 = design.pid.a[0]
    c[CtrlCoef.PID_B0:CtrlCoef.PID_B2 + 1] = [v / a0 for v in design.pid.b]
    c[CtrlCoef.PID_A1], c[CtrlCoef.PID_A2] = design.pid.a[1] / a0, design.pid.a[2] / a0
    # G_ffc (Tustin) as two second-order sections (order <= 4; a missing section is the identity)
    sos = [tuple(sec) for sec in design.gffc.sos_z]
    if len(sos) > 2:
        raise ValueError(f"fused G_ffc supports order <= 4, got {len(sos)} sections")
    sos += [(1.0, 0.0, 0.0, 1.0, 0.0, 0.0)] * (2 - len(sos))
    (gb0, gb1, gb2, ga0, ga1, ga2), (hb0, hb1, hb2, ha0, ha1, ha2) = sos
    c[CtrlCoef.GFFC1_B0:CtrlCoef.GFFC1_A2 + 1] = [v / ga0 for v in (gb0, gb1, gb2, ga1, ga2)]
    c[CtrlCoef.GFFC2_B0:CtrlCoef.GFFC2_A2 + 1] = [v / ha0 for v in (hb0, hb1, hb2, ha1, ha2)]
    # SMC (15)-(24); (20) has no e_i term and u_eq's x_c and r_c gains are opposite (both come
    # from e_c' = r_c - x_c), so u_eq = qr (r_c - x_c) + ...: one product less, no cancellation
    sd = design.smc
    c[CtrlCoef.SMC_S0:CtrlCoef.SMC_S4 + 1] = sd.S
    q0, q1, q2, q3, q4 = sd.ueq_x
    if q0 != 0.0 or not math.isclose(q1, -sd.ueq_r, rel_tol=1e-12):
        raise ValueError(f"u_eq (20) gains {sd.ueq_x}, {sd.ueq_r} do not have the structure of (17)-(18)")
    c[CtrlCoef.SMC_Q2], c[CtrlCoef.SMC_Q3], c[CtrlCoef.SMC_Q4], c[CtrlCoef.SMC_QR] = q2, q3, q4, sd.ueq_r
    c[CtrlCoef.SMC_K_SW1], c[CtrlCoef.SMC_K_SW2], c[CtrlCoef.SMC_EPS] = sd.k_sw1_V, sd.k_sw2, sd.eps
    (c[CtrlCoef.LPF_PHI11], c[CtrlCoef.LPF_PHI12]), (c[CtrlCoef.LPF_PHI21], c[CtrlCoef.LPF_PHI22]) = (
        sd.lpf_Phi)
    c[CtrlCoef.LPF_GAMMA1], c[CtrlCoef.LPF_GAMMA2] = sd.lpf_Gamma
    c[CtrlCoef.LPF_C1], c[CtrlCoef.LPF_C2] = sd.lpf_C
    c[CtrlCoef.SMC_TS] = sd.ts
    # lead-lag (benchmark), Tustin
    l0 = design.leadlag.den_z[0]
    c[CtrlCoef.LL_B0:CtrlCoef.LL_B2 + 1] = [v / l0 for v in design.leadlag.num_z]
    c[CtrlCoef.LL_A1], c[CtrlCoef.LL_A2] = design.leadlag.den_z[1] / l0, design.leadlag.den_z[2] / l0
    c[CtrlCoef.SLIDING] = 1.0 if sliding_mode else 0.0
    return c


def _section_dc(c: np.ndarray, b0: int) -> float:
    """DC gain of the second-order section whose b0, b1, b2, a1, a2 start at slot ``b0``."""
    gb0, gb1, gb2, ga1, ga2 = c[b0:b0 + 5]
    return float((gb0 + gb1 + gb2) / (1.0 + ga1 + ga2))


def initial_state(c: np.ndarray, x_f0: float) -> np.ndarray:
    """At rest with x_f = x_c = r = x_f0 (m), lens centred, commands zero: every state consistent."""
    s = np.zeros(len(CtrlState))
    s[CtrlState.KF_XC] = x_f0  # d = dv = vc = 0: an equilibrium of (8) with u = 0
    # G_ffc's sections at steady state for the constant input x_f0 (DC gain 1): output x_f0
    g_dc, h_dc = _section_dc(c, CtrlCoef.GFFC1_B0), _section_dc(c, CtrlCoef.GFFC2_B0)
    s[CtrlState.GFFC1_S2] = (c[CtrlCoef.GFFC1_B2] - c[CtrlCoef.GFFC1_A2] * g_dc) * x_f0
    s[CtrlState.GFFC1_S1] = ((c[CtrlCoef.GFFC1_B1] - c[CtrlCoef.GFFC1_A1] * g_dc) * x_f0
                             + s[CtrlState.GFFC1_S2])
    x1 = g_dc * x_f0
    s[CtrlState.GFFC2_S2] = (c[CtrlCoef.GFFC2_B2] - c[CtrlCoef.GFFC2_A2] * h_dc) * x1
    s[CtrlState.GFFC2_S1] = ((c[CtrlCoef.GFFC2_B1] - c[CtrlCoef.GFFC2_A1] * h_dc) * x1
                             + s[CtrlState.GFFC2_S2])
    s[CtrlState.SMC_E_I] = -c[CtrlCoef.SMC_S1] * x_f0 / c[CtrlCoef.SMC_S0]  # sigma = 0 at rest
    s[CtrlState.R_C] = x_f0
    s[CtrlState.U_FF] = c[CtrlCoef.FF_K] * x_f0  # (k r)/K_af, cancelled by the decoupling
    s[CtrlState.U_DEC] = -s[CtrlState.U_FF]
    return s


@njit(STEP_SIGNATURE, cache=True)  # the compiled controllers' one interface (dsa_mj/control/kernel.py)
def step(c, s, x_f, r, r_d, r_dd):
    """One tick: y[n] = x_f (m) and r, r', r'' (m, m/s, m/s^2) -> (status, u_f, u_c) in V.

    status OK; BAD_INPUT (a non-finite input: nothing changed); BAD_OUTPUT (a non-finite
    command: the state is corrupt). ``c`` from :func:`coefficients`, ``s`` is updated in place.
    """
    t = x_f + r + r_d + r_dd
    if t - t != 0.0:  # nan or inf in any input
        return CtrlStatus.BAD_INPUT, 0.0, 0.0
    d, dv, xc, vc = s[CtrlState.KF_D], s[CtrlState.KF_DV], s[CtrlState.KF_XC], s[CtrlState.KF_VC]
    u_f_prev, u_c_prev = s[CtrlState.U_F_PREV], s[CtrlState.U_C_PREV]
    u_f_prev2, u_c_prev2 = s[CtrlState.U_F_PREV2], s[CtrlState.U_C_PREV2]
    s[CtrlState.N_STEPS] += 1.0
    # -- Kalman (Sec. 4.1), relative coordinates, with the command delay (docs/design.md §11):
    # z[n|n-1] = Az z[n-1|n-1] + B0z u[n-1] + B1z u[n-2] (B1z = 0 without it: the same sums)
    pd = (c[CtrlCoef.KF_A00] * d + c[CtrlCoef.KF_A01] * dv + c[CtrlCoef.KF_B00] * u_f_prev
          + c[CtrlCoef.KF_B01] * u_c_prev + c[CtrlCoef.KF_D00] * u_f_prev2 + c[CtrlCoef.KF_D01] * u_c_prev2)
    pdv = (c[CtrlCoef.KF_A10] * d + c[CtrlCoef.KF_A11] * dv + c[CtrlCoef.KF_B10] * u_f_prev
           + c[CtrlCoef.KF_B11] * u_c_prev + c[CtrlCoef.KF_D10] * u_f_prev2 + c[CtrlCoef.KF_D11] * u_c_prev2)
    pc = (c[CtrlCoef.KF_A22] * xc + c[CtrlCoef.KF_A23] * vc + c[CtrlCoef.KF_B21] * u_c_prev
          + c[CtrlCoef.KF_D21] * u_c_prev2)
    pw = c[CtrlCoef.KF_A33] * vc + c[CtrlCoef.KF_B31] * u_c_prev + c[CtrlCoef.KF_D31] * u_c_prev2
    # (9) z[n|n] = z[n|n-1] + Mz (y[n] - x_f[n|n-1]), x_f = d + x_c: the control uses x[n|n]
    inn = x_f - pd - pc
    d = pd + c[CtrlCoef.KF_M0] * inn
    dv = pdv + c[CtrlCoef.KF_M1] * inn
    xc = pc + c[CtrlCoef.KF_M2] * inn
    vc = pw + c[CtrlCoef.KF_M3] * inn
    # -- tamed PID (12) on e = r - x_f, transposed direct form II
    e = r - x_f
    u_pid = c[CtrlCoef.PID_B0] * e + s[CtrlState.PID_S1]
    s[CtrlState.PID_S1] = c[CtrlCoef.PID_B1] * e - c[CtrlCoef.PID_A1] * u_pid + s[CtrlState.PID_S2]
    s[CtrlState.PID_S2] = c[CtrlCoef.PID_B2] * e - c[CtrlCoef.PID_A2] * u_pid
    # -- fine feedforward K_af^-1 P_f^-1 (4) and decoupling K_af^-1 P_d (6) on the estimates:
    # u_ff + u_dec = (m_f r'' + LPF[k (r - xhat_c) + c (r' - xhatdot_c)]) / K_af
    f_dec = (c[CtrlCoef.DEC_A] * s[CtrlState.DEC_F] + c[CtrlCoef.DEC_K] * (r - xc)
             + c[CtrlCoef.DEC_C] * (r_d - vc))
    s[CtrlState.DEC_F] = f_dec
    u_m = c[CtrlCoef.FF_M] * r_dd
    u_f = u_pid + u_m + f_dec
    u_ff = u_m + c[CtrlCoef.FF_C] * r_d + c[CtrlCoef.FF_K] * r  # recorded: (m_f r'' + c r' + k r)/K_af
    s[CtrlState.U_DEC] = f_dec - u_ff + u_m  # and -(k xhat_c + c xhatdot_c)/K_af, low-passed
    s[CtrlState.U_FF] = u_ff
    s[CtrlState.U_PID] = u_pid
    if c[CtrlCoef.SLIDING] != 0.0:
        # -- coarse reference: blend first, shape after: r_c = G_ffc((1 - alpha) r + alpha x_f)
        v = c[CtrlCoef.BETA] * r + c[CtrlCoef.ALPHA] * x_f
        w = c[CtrlCoef.GFFC1_B0] * v + s[CtrlState.GFFC1_S1]
        s[CtrlState.GFFC1_S1] = (c[CtrlCoef.GFFC1_B1] * v - c[CtrlCoef.GFFC1_A1] * w
                                 + s[CtrlState.GFFC1_S2])
        s[CtrlState.GFFC1_S2] = c[CtrlCoef.GFFC1_B2] * v - c[CtrlCoef.GFFC1_A2] * w
        r_c = c[CtrlCoef.GFFC2_B0] * w + s[CtrlState.GFFC2_S1]
        s[CtrlState.GFFC2_S1] = (c[CtrlCoef.GFFC2_B1] * w - c[CtrlCoef.GFFC2_A1] * r_c
                                 + s[CtrlState.GFFC2_S2])
        s[CtrlState.GFFC2_S2] = c[CtrlCoef.GFFC2_B2] * w - c[CtrlCoef.GFFC2_A2] * r_c
        # -- SMC (Sec. 4.3) on x_a = [e_i, xhat_c, xhatdot_c, x_lpf1, x_lpf2]
        l1, l2 = s[CtrlState.LPF_X1], s[CtrlState.LPF_X2]
        u_c = c[CtrlCoef.LPF_C1] * l1 + c[CtrlCoef.LPF_C2] * l2  # (15)
        sigma = (c[CtrlCoef.SMC_S0] * s[CtrlState.SMC_E_I] + c[CtrlCoef.SMC_S1] * xc  # (19)
                 + c[CtrlCoef.SMC_S2] * vc + c[CtrlCoef.SMC_S3] * l1 + c[CtrlCoef.SMC_S4] * l2)
        u_eq = (c[CtrlCoef.SMC_QR] * (r_c - xc) + c[CtrlCoef.SMC_Q2] * vc  # (20)
                + c[CtrlCoef.SMC_Q3] * l1 + c[CtrlCoef.SMC_Q4] * l2)
        abs_sigma = sigma if sigma >= 0.0 else -sigma
        u_a = (u_eq - c[CtrlCoef.SMC_K_SW1] * sigma / (abs_sigma + c[CtrlCoef.SMC_EPS])  # (23), (24) smoothed
               - c[CtrlCoef.SMC_K_SW2] * sigma)
        # (15), ZOH
        s[CtrlState.LPF_X1] = (c[CtrlCoef.LPF_PHI11] * l1 + c[CtrlCoef.LPF_PHI12] * l2
                               + c[CtrlCoef.LPF_GAMMA1] * u_a)
        s[CtrlState.LPF_X2] = (c[CtrlCoef.LPF_PHI21] * l1 + c[CtrlCoef.LPF_PHI22] * l2
                               + c[CtrlCoef.LPF_GAMMA2] * u_a)
        s[CtrlState.SMC_E_I] += c[CtrlCoef.SMC_TS] * (r_c - xc)
    else:
        # -- benchmark: master-slave r_c = x_f, lead-lag on e_c = r_c - xhat_c + feedforward
        r_c = x_f
        sigma = 0.0
        e_c = r_c - xc
        u_ll = c[CtrlCoef.LL_B0] * e_c + s[CtrlState.LL_S1]
        s[CtrlState.LL_S1] = c[CtrlCoef.LL_B1] * e_c - c[CtrlCoef.LL_A1] * u_ll + s[CtrlState.LL_S2]
        s[CtrlState.LL_S2] = c[CtrlCoef.LL_B2] * e_c - c[CtrlCoef.LL_A2] * u_ll
        u_c = u_ll + c[CtrlCoef.FF_COARSE] * r_dd
    # -- limits of the rig; the Kalman filter is fed what is applied
    u_f_max, u_c_max = c[CtrlCoef.U_F_MAX], c[CtrlCoef.U_C_MAX]
    if u_f > u_f_max:
        u_f = u_f_max
    elif u_f < -u_f_max:
        u_f = -u_f_max
    if u_c > u_c_max:
        u_c = u_c_max
    elif u_c < -u_c_max:
        u_c = -u_c_max
    s[CtrlState.KF_D], s[CtrlState.KF_DV], s[CtrlState.KF_XC], s[CtrlState.KF_VC] = d, dv, xc, vc
    s[CtrlState.R_C], s[CtrlState.SIGMA] = r_c, sigma
    if u_f != u_f or u_c != u_c:  # NaN passes the comparisons above (inf does not)
        return CtrlStatus.BAD_OUTPUT, u_f, u_c
    s[CtrlState.U_F_PREV2], s[CtrlState.U_C_PREV2] = u_f_prev, u_c_prev
    s[CtrlState.U_F_PREV], s[CtrlState.U_C_PREV] = u_f, u_c
    return CtrlStatus.OK, u_f, u_c


# ``step`` compiles in slots.py's numbering (dsa_mj.kernels.cache)
flush_if_stale([step], ("control/fused.py", "control/kernel.py", "kernels/slots.py"), "fused.inlined.sha256")
