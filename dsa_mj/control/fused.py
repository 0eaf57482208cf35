"""The controllers of Fig. 12 as one compiled difference equation per tick (numba).

The blocks of :mod:`dsa_mj.control` (kalman, pid, shaping, smc, leadlag) fused into one step:
``coefficients(design, sliding_mode)`` folds a Design into a float array (slot names below),
``initial_state(coef, x_f0)`` is the rest state, and the jitted ``step(coef, state, x_f, r, r_d,
r_dd) -> (status, u_f, u_c)`` advances one tick. The same kernel serves the per-tick Python
controllers of dsa_mj/control/dsa.py (through numba's dispatcher, ~1 us a call) and the compiled
closed loop of dsa_mj/fastloop.py (called inline); :mod:`dsa_mj.control.reference` composes the
blocks readably and tests check that both agree tick by tick.

Units: the state holds m, m/s and V; the coefficients are the discrete-time gains of the design.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import Design

OK, BAD_INPUT, BAD_OUTPUT = 0, 1, 2  #: ``step`` status

# ---- coefficient slots -------------------------------------------------------------------------
(MK, CK, KK, A_DEC, KB, CB, FF_COARSE, U_F_MAX, U_C_MAX, ALPHA, BETA,
 Z00, Z01, Z10, Z11, Z22, Z23, Z33, ZB00, ZB01, ZB10, ZB11, ZB21, ZB31, MZ0, MZ1, MZ2, MZ3,
 PB0, PB1, PB2, PA1, PA2,
 GB0, GB1, GB2, GA1, GA2, HB0, HB1, HB2, HA1, HA2,
 S0, S1, S2, S3, S4, Q2, Q3, Q4, QR, K_SW1, K_SW2, EPS, F11, F12, F21, F22, H1, H2, C1, C2, TS,
 LB0, LB1, LB2, LA1, LA2, SLIDING, N_COEF) = range(71)

# ---- state slots -------------------------------------------------------------------------------
# Kalman z[n|n] = [d, dv, xc, vc] with d = x_f - x_c, dv = xdot_f - xdot_c (xhat_c = XC,
# xhatdot_c = VC); u[n-1] (= the last u_f, u_c); PID; decoupling low-pass; G_ffc's two sections;
# SMC integral and LPF; lead-lag; then the signals kept for recording.
(N_STEPS, D, DV, XC, VC, U_F_PREV, U_C_PREV, PS1, PS2, F_DEC, GS1, GS2, HS1, HS2, E_I, L1, L2,
 LS1, LS2, R_C, SIGMA, U_FF, U_PID, U_DEC, N_STATE) = range(25)


def relative_kalman(design: Design) -> tuple[list[list[float]], list[list[float]], list[float]]:
    """(Az, Bz, Mz) = (T Ad T^-1, T Bd, T M) for z = T x = [x_f - x_c, xdot_f - xdot_c, x_c, xdot_c].

    (8) splits into the fine oscillator (d, dv) driven by u_f and u_c and the coarse double
    integrator (x_c, xdot_c) driven by u_c, so T Ad T^-1 is block diagonal (11 products instead of
    24). Checks that the entries which that structure makes zero are zero to rounding, and zeroes
    them: Az is block diagonal, u_f does not reach (x_c, xdot_c), and xdot_c does not depend on x_c.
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
    Bz = mul(T, [list(r) for r in kd.Bd])
    Mz = [row[0] for row in mul(T, [[v] for v in kd.M])]
    zeros = [(Az, i, j) for i in range(4) for j in range(4) if (i < 2) != (j < 2)]
    zeros += [(Az, 3, 2), (Bz, 2, 0), (Bz, 3, 0)]
    for X, i, j in zeros:
        scale = max(abs(v) for row in X for v in row)
        if abs(X[i][j]) > 1e-12 * scale:
            raise ValueError(f"Kalman model is not of the form (8): entry ({i},{j}) = {X[i][j]!r}")
        X[i][j] = 0.0
    return Az, Bz, Mz


def coefficients(design: Design, sliding_mode: bool) -> np.ndarray:
    """Every gain of Fig. 12(a) (``sliding_mode``) or Fig. 12(b) in one array (slots above)."""
    c = np.zeros(N_COEF)
    m = design.model
    c[MK], c[CK], c[KK] = m.m_f / m.K_af, m.c / m.K_af, m.k / m.K_af  # K_af^-1 folded in
    a_dec = design.decoupling.pole  # one-pole low-pass of the estimated coupling force
    c[A_DEC], c[KB], c[CB] = a_dec, (1.0 - a_dec) * c[KK], (1.0 - a_dec) * c[CK]
    c[FF_COARSE] = m.m_c / m.K_ac
    c[U_F_MAX], c[U_C_MAX] = design.u_f_max, design.u_c_max
    c[ALPHA], c[BETA] = design.alpha, 1.0 - design.alpha
    Az, Bz, Mz = relative_kalman(design)
    c[Z00], c[Z01], c[Z10], c[Z11] = Az[0][0], Az[0][1], Az[1][0], Az[1][1]
    c[Z22], c[Z23], c[Z33] = Az[2][2], Az[2][3], Az[3][3]
    c[ZB00], c[ZB01], c[ZB10], c[ZB11] = Bz[0][0], Bz[0][1], Bz[1][0], Bz[1][1]
    c[ZB21], c[ZB31] = Bz[2][1], Bz[3][1]
    c[MZ0:MZ3 + 1] = Mz
    # tamed PID (12), Tustin, transposed direct form II
    a0 = design.pid.a[0]
    c[PB0:PB2 + 1] = [v / a0 for v in design.pid.b]
    c[PA1], c[PA2] = design.pid.a[1] / a0, design.pid.a[2] / a0
    # G_ffc (Tustin) as two second-order sections (order <= 4; a missing section is the identity)
    sos = [tuple(sec) for sec in design.gffc.sos_z]
    if len(sos) > 2:
        raise ValueError(f"fused G_ffc supports order <= 4, got {len(sos)} sections")
    sos += [(1.0, 0.0, 0.0, 1.0, 0.0, 0.0)] * (2 - len(sos))
    (gb0, gb1, gb2, ga0, ga1, ga2), (hb0, hb1, hb2, ha0, ha1, ha2) = sos
    c[GB0:GA2 + 1] = [v / ga0 for v in (gb0, gb1, gb2, ga1, ga2)]
    c[HB0:HA2 + 1] = [v / ha0 for v in (hb0, hb1, hb2, ha1, ha2)]
    # SMC (15)-(24); (20) has no e_i term and u_eq's x_c and r_c gains are opposite (both come
    # from e_c' = r_c - x_c), so u_eq = qr (r_c - x_c) + ...: one product less, no cancellation
    sd = design.smc
    c[S0:S4 + 1] = sd.S
    q0, q1, q2, q3, q4 = sd.ueq_x
    if q0 != 0.0 or not math.isclose(q1, -sd.ueq_r, rel_tol=1e-12):
        raise ValueError(f"u_eq (20) gains {sd.ueq_x}, {sd.ueq_r} do not have the structure of (17)-(18)")
    c[Q2], c[Q3], c[Q4], c[QR] = q2, q3, q4, sd.ueq_r
    c[K_SW1], c[K_SW2], c[EPS] = sd.k_sw1_V, sd.k_sw2, sd.eps
    (c[F11], c[F12]), (c[F21], c[F22]) = sd.lpf_Phi
    c[H1], c[H2] = sd.lpf_Gamma
    c[C1], c[C2] = sd.lpf_C
    c[TS] = sd.ts
    # lead-lag (benchmark), Tustin
    l0 = design.leadlag.den_z[0]
    c[LB0:LB2 + 1] = [v / l0 for v in design.leadlag.num_z]
    c[LA1], c[LA2] = design.leadlag.den_z[1] / l0, design.leadlag.den_z[2] / l0
    c[SLIDING] = 1.0 if sliding_mode else 0.0
    return c


def _section_dc(c: np.ndarray, b0: int) -> float:
    """DC gain of the second-order section whose b0, b1, b2, a1, a2 start at slot ``b0``."""
    gb0, gb1, gb2, ga1, ga2 = c[b0:b0 + 5]
    return float((gb0 + gb1 + gb2) / (1.0 + ga1 + ga2))


def initial_state(c: np.ndarray, x_f0: float) -> np.ndarray:
    """At rest with x_f = x_c = r = x_f0 (m), lens centred, commands zero: every state consistent."""
    s = np.zeros(N_STATE)
    s[XC] = x_f0  # d = dv = vc = 0: an equilibrium of (8) with u = 0
    # G_ffc's sections at steady state for the constant input x_f0 (DC gain 1): output x_f0
    g_dc, h_dc = _section_dc(c, GB0), _section_dc(c, HB0)
    s[GS2] = (c[GB2] - c[GA2] * g_dc) * x_f0
    s[GS1] = (c[GB1] - c[GA1] * g_dc) * x_f0 + s[GS2]
    x1 = g_dc * x_f0
    s[HS2] = (c[HB2] - c[HA2] * h_dc) * x1
    s[HS1] = (c[HB1] - c[HA1] * h_dc) * x1 + s[HS2]
    s[E_I] = -c[S1] * x_f0 / c[S0]  # sigma = 0 at rest
    s[R_C] = x_f0
    s[U_FF] = c[KK] * x_f0  # (k r)/K_af, cancelled by the decoupling
    s[U_DEC] = -s[U_FF]
    return s


@njit("Tuple((int64, float64, float64))(float64[::1], float64[::1], float64, float64, float64, float64)",
      cache=True)
def step(c, s, x_f, r, r_d, r_dd):
    """One tick: y[n] = x_f (m) and r, r', r'' (m, m/s, m/s^2) -> (status, u_f, u_c) in V.

    status OK; BAD_INPUT (a non-finite input: nothing changed); BAD_OUTPUT (a non-finite
    command: the state is corrupt). ``c`` from :func:`coefficients`, ``s`` is updated in place.
    """
    t = x_f + r + r_d + r_dd
    if t - t != 0.0:  # nan or inf in any input
        return BAD_INPUT, 0.0, 0.0
    d, dv, xc, vc = s[D], s[DV], s[XC], s[VC]
    u_f_prev, u_c_prev = s[U_F_PREV], s[U_C_PREV]
    s[N_STEPS] += 1.0
    # -- Kalman (Sec. 4.1), relative coordinates: z[n|n-1] = Az z[n-1|n-1] + Bz u[n-1]
    pd = c[Z00] * d + c[Z01] * dv + c[ZB00] * u_f_prev + c[ZB01] * u_c_prev
    pdv = c[Z10] * d + c[Z11] * dv + c[ZB10] * u_f_prev + c[ZB11] * u_c_prev
    pc = c[Z22] * xc + c[Z23] * vc + c[ZB21] * u_c_prev
    pw = c[Z33] * vc + c[ZB31] * u_c_prev
    # (9) z[n|n] = z[n|n-1] + Mz (y[n] - x_f[n|n-1]), x_f = d + x_c: the control uses x[n|n]
    inn = x_f - pd - pc
    d = pd + c[MZ0] * inn
    dv = pdv + c[MZ1] * inn
    xc = pc + c[MZ2] * inn
    vc = pw + c[MZ3] * inn
    # -- tamed PID (12) on e = r - x_f, transposed direct form II
    e = r - x_f
    u_pid = c[PB0] * e + s[PS1]
    s[PS1] = c[PB1] * e - c[PA1] * u_pid + s[PS2]
    s[PS2] = c[PB2] * e - c[PA2] * u_pid
    # -- fine feedforward K_af^-1 P_f^-1 (4) and decoupling K_af^-1 P_d (6) on the estimates:
    # u_ff + u_dec = (m_f r'' + LPF[k (r - xhat_c) + c (r' - xhatdot_c)]) / K_af
    f_dec = c[A_DEC] * s[F_DEC] + c[KB] * (r - xc) + c[CB] * (r_d - vc)
    s[F_DEC] = f_dec
    u_m = c[MK] * r_dd
    u_f = u_pid + u_m + f_dec
    u_ff = u_m + c[CK] * r_d + c[KK] * r  # for the record: (m_f r'' + c r' + k r)/K_af
    s[U_DEC] = f_dec - u_ff + u_m  # and -(k xhat_c + c xhatdot_c)/K_af, low-passed
    s[U_FF] = u_ff
    s[U_PID] = u_pid
    if c[SLIDING] != 0.0:
        # -- coarse reference: blend first, shape after: r_c = G_ffc((1 - alpha) r + alpha x_f)
        v = c[BETA] * r + c[ALPHA] * x_f
        w = c[GB0] * v + s[GS1]
        s[GS1] = c[GB1] * v - c[GA1] * w + s[GS2]
        s[GS2] = c[GB2] * v - c[GA2] * w
        r_c = c[HB0] * w + s[HS1]
        s[HS1] = c[HB1] * w - c[HA1] * r_c + s[HS2]
        s[HS2] = c[HB2] * w - c[HA2] * r_c
        # -- SMC (Sec. 4.3) on x_a = [e_i, xhat_c, xhatdot_c, x_lpf1, x_lpf2]
        l1, l2 = s[L1], s[L2]
        u_c = c[C1] * l1 + c[C2] * l2  # (15)
        sigma = c[S0] * s[E_I] + c[S1] * xc + c[S2] * vc + c[S3] * l1 + c[S4] * l2  # (19)
        u_eq = c[QR] * (r_c - xc) + c[Q2] * vc + c[Q3] * l1 + c[Q4] * l2  # (20)
        abs_sigma = sigma if sigma >= 0.0 else -sigma
        u_a = u_eq - c[K_SW1] * sigma / (abs_sigma + c[EPS]) - c[K_SW2] * sigma  # (23), (24) smoothed
        s[L1] = c[F11] * l1 + c[F12] * l2 + c[H1] * u_a  # (15), ZOH
        s[L2] = c[F21] * l1 + c[F22] * l2 + c[H2] * u_a
        s[E_I] += c[TS] * (r_c - xc)
    else:
        # -- benchmark: master-slave r_c = x_f, lead-lag on e_c = r_c - xhat_c + feedforward
        r_c = x_f
        sigma = 0.0
        e_c = r_c - xc
        u_ll = c[LB0] * e_c + s[LS1]
        s[LS1] = c[LB1] * e_c - c[LA1] * u_ll + s[LS2]
        s[LS2] = c[LB2] * e_c - c[LA2] * u_ll
        u_c = u_ll + c[FF_COARSE] * r_dd
    # -- limits of the rig; the Kalman filter is fed what is applied
    u_f_max, u_c_max = c[U_F_MAX], c[U_C_MAX]
    if u_f > u_f_max:
        u_f = u_f_max
    elif u_f < -u_f_max:
        u_f = -u_f_max
    if u_c > u_c_max:
        u_c = u_c_max
    elif u_c < -u_c_max:
        u_c = -u_c_max
    s[D], s[DV], s[XC], s[VC] = d, dv, xc, vc
    s[R_C], s[SIGMA] = r_c, sigma
    if u_f != u_f or u_c != u_c:  # NaN passes the comparisons above (inf does not)
        return BAD_OUTPUT, u_f, u_c
    s[U_F_PREV], s[U_C_PREV] = u_f, u_c
    return OK, u_f, u_c
