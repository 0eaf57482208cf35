"""The two control systems of the paper as 20 kHz controllers: Fig. 12(a) and Fig. 12(b).

Runtime interface (called by the loop once per tick n; timing contract of dsa_mj/rig.py):

    ctrl = DSAController(make_design())
    ctrl.reset(x_f0)                             # at rest, x_f = x_c = x_f0 (m)
    u_f, u_c = ctrl.step(x_f, r, r_d, r_dd)      # y[n] and the reference at tick n -> u[n] (V)

x_f is the measured fine position at tick n (m); r, r_d, r_dd the reference and its exact first
and second derivatives at tick n (m, m/s, m/s^2). u[n] is held over [n Ts, (n+1) Ts).
After ``step``, plain float attributes hold the signals for recording: r_c, sigma, xhat_f, xhat_c,
xhatdot_c, u_ff (fine feedforward), u_pid, u_dec (decoupling), u_f, u_c; ``n`` counts the steps.

Composition of Fig. 12(a) (Sec. 4.4; Fig. 12 itself is not in the text):
* observer: the steady-state Kalman filter (Sec. 4.1) on y = x_f and the applied u_f, u_c;
* decoupling ("prefilter" K_af^-1 P_d^-1): u_f += -(k xhat_c + c xhatdot_c)/K_af, cancelling the
  coupling force of (2) (without it the fine coil would need ~160 V to hold 100 mm);
* fine feedforward K_af^-1 P_f^-1: u_f += (m_f r'' + c r' + k r)/K_af;
  the two together are (m_f r'' + P_d (r - xhat_c))/K_af, and the estimated relative coupling
  force P_d (r - xhat_c) passes a one-pole low-pass (DecouplingDesign.lpf_hz, 200 Hz): with the raw
  estimates the decoupling is a second, high-gain feedback path from x_f to u_f (the Kalman filter
  reads unexplained x_f motion as carriage motion) that raises the fine loop's peak |S| from 5.8 to
  10.1 dB (6.2 dB with the low-pass). Filtering the relative force (small, slow) rather than
  k xhat_c keeps the lag off k r;
* fine feedback: the tamed PID (12) on e = r - x_f;
* coarse reference, blend first and shape after: r_c = G_ffc((1 - alpha) r + alpha x_f).
  Read literally, r_c = (1 - alpha) G_ffc(r) + alpha x_f passes alpha x_f around G_ffc and leaves
  alpha times the sliding loop's velocity lag (~13 ms: ~2 mm of x_f - x_c at 0.33 m/s, beyond the
  +-1 mm stroke); blending first keeps x_f - x_c well inside the stroke, as Fig. 14(i)(j) shows;
* coarse feedback: the SMC (Sec. 4.3) on r_c and the Kalman estimates xhat_c, xhatdot_c.
Fig. 12(b), the benchmark: the same fine part; master-slave (alpha = 1, r_c = x_f, no G_ffc) and a
lead-lag on e_c = r_c - xhat_c, with the coarse feedforward m_c r''/K_ac added to u_c (Sec. 4.5).

Commands are limited to what the rig applies (fine amplifier +-u_f_max; coarse +-u_c_max, the
smaller of the servo input range and F_max/K_ac), and the Kalman filter is fed the limited values.
A non-finite measurement or reference raises ValueError (the hardware supervisor relies on it);
no non-finite command is ever returned.

Speed: the difference equations of the blocks in :mod:`dsa_mj.control` (kalman, pid, shaping,
smc, leadlag) are fused here into one closure over float locals (no attribute look-ups, no numpy,
no per-tick allocation beyond floats). :mod:`dsa_mj.control.reference` composes the same blocks
readably; tests check that both agree tick by tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import Design


StepFn = Callable[[float, float, float, float], tuple[float, float]]


def _bad_input(n: int, x_f: float, r: float, r_d: float, r_dd: float) -> ValueError:
    bad = [f"{k}={v!r}" for k, v in (("x_f", x_f), ("r", r), ("r_d", r_d), ("r_dd", r_dd))
           if not math.isfinite(v)]
    return ValueError(f"controller input at step {n} is not finite: {', '.join(bad)}")


def _bad_output(n: int, u_f: float, u_c: float) -> ValueError:
    return ValueError(f"controller produced a non-finite command at step {n} (u_f={u_f!r}, u_c={u_c!r}); "
                      "its state is corrupt: reset() it")


def _check_x0(x_f0: float) -> float:
    x_f0 = float(x_f0)
    if not math.isfinite(x_f0):
        raise ValueError(f"reset: x_f0 must be finite, got {x_f0!r}")
    return x_f0


def _relative_kalman(design: Design) -> tuple[list[list[float]], list[list[float]], list[float]]:
    """(Az, Bz, Mz) = (T Ad T^-1, T Bd, T M) for z = T x = [x_f - x_c, xdot_f - xdot_c, x_c, xdot_c].

    Checks that the entries which the structure of (8) makes zero are zero to rounding, and zeroes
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


def _build(ctrl: _Controller, design: Design, sliding_mode: bool) -> tuple[StepFn, Callable[[float], None]]:
    """The fused step and reset closures of Fig. 12(a) (sliding_mode) or Fig. 12(b)."""
    m = design.model
    m_f, c, k, K_af = m.m_f, m.c, m.k, m.K_af
    mK, cK, kK = m_f / K_af, c / K_af, k / K_af  # K_af^-1 folded into the feedforward gains
    a_dec = design.decoupling.pole  # one-pole low-pass of the estimated coupling force
    kb, cb = (1.0 - a_dec) * kK, (1.0 - a_dec) * cK  # its input gains, in V
    ff_coarse = m.m_c / m.K_ac
    u_f_max, u_c_max = design.u_f_max, design.u_c_max
    alpha = design.alpha
    beta = 1.0 - alpha
    # Kalman (8)-(9) in relative coordinates z = [d, dv, x_c, xdot_c], d = x_f - x_c, dv = xdot_f - xdot_c:
    # (8) splits into the fine oscillator (d, dv) driven by u_f and u_c and the coarse double
    # integrator (x_c, xdot_c) driven by u_c, so T Ad T^-1 is block diagonal (11 products instead of 24)
    Az, Bz, (mz0, mz1, mz2, mz3) = _relative_kalman(design)
    (z00, z01), (z10, z11) = Az[0][:2], Az[1][:2]
    z22, z23, z33 = Az[2][2], Az[2][3], Az[3][3]
    (zb00, zb01), (zb10, zb11) = Bz[0], Bz[1]
    zb21, zb31 = Bz[2][1], Bz[3][1]
    # tamed PID (12), Tustin, transposed direct form II
    pb0, pb1, pb2 = (v / design.pid.a[0] for v in design.pid.b)
    _, pa1, pa2 = (v / design.pid.a[0] for v in design.pid.a)
    # G_ffc (Tustin) as two second-order sections (order <= 4; a missing section is the identity)
    sos = [tuple(sec) for sec in design.gffc.sos_z]
    if len(sos) > 2:
        raise ValueError(f"fused G_ffc supports order <= 4, got {len(sos)} sections")
    sos += [(1.0, 0.0, 0.0, 1.0, 0.0, 0.0)] * (2 - len(sos))
    sos = [tuple(v / sec[3] for v in sec) for sec in sos]  # a0 = 1
    (gb0, gb1, gb2, _, ga1, ga2), (hb0, hb1, hb2, _, ha1, ha2) = sos
    g_dc = (gb0 + gb1 + gb2) / (1.0 + ga1 + ga2)
    h_dc = (hb0 + hb1 + hb2) / (1.0 + ha1 + ha2)
    # SMC (15)-(24); (20) has no e_i term and u_eq's x_c and r_c gains are opposite (both come
    # from e_c' = r_c - x_c), so u_eq = qr (r_c - x_c) + ...: one product less, no cancellation
    sd = design.smc
    S0, S1, S2, S3, S4 = sd.S
    q0, q1, q2, q3, q4 = sd.ueq_x
    qr = sd.ueq_r
    if q0 != 0.0 or not math.isclose(q1, -qr, rel_tol=1e-12):
        raise ValueError(f"u_eq (20) gains {sd.ueq_x}, {qr} do not have the structure of (17)-(18)")
    k_sw1, k_sw2, eps = sd.k_sw1_V, sd.k_sw2, sd.eps
    (f11, f12), (f21, f22) = sd.lpf_Phi
    h1, h2 = sd.lpf_Gamma
    c1, c2 = sd.lpf_C
    ts = sd.ts
    # lead-lag (benchmark), Tustin
    lb0, lb1, lb2 = (v / design.leadlag.den_z[0] for v in design.leadlag.num_z)
    _, la1, la2 = (v / design.leadlag.den_z[0] for v in design.leadlag.den_z)

    # ---- state (reset() sets it) ----
    n = 0
    d = dv = xc = vc = 0.0  # Kalman z[n-1|n-1], then z[n|n]
    u_f_prev = u_c_prev = 0.0  # u[n-1], applied over the last tick
    ps1 = ps2 = 0.0  # PID
    f_dec = 0.0  # low-passed (k (r - xhat_c) + c (r' - xhatdot_c)) / K_af, V
    gs1 = gs2 = hs1 = hs2 = 0.0  # G_ffc, two sections
    e_i = l1 = l2 = 0.0  # SMC: integral of e_c, LPF
    ls1 = ls2 = 0.0  # lead-lag

    def reset(x_f0: float = 0.0) -> None:
        nonlocal n, d, dv, xc, vc, u_f_prev, u_c_prev, ps1, ps2, f_dec
        nonlocal gs1, gs2, hs1, hs2, e_i, l1, l2, ls1, ls2
        x0 = _check_x0(x_f0)
        n = 0
        d = dv = vc = 0.0  # at rest, lens centred: an equilibrium of (8) with u = 0
        xc = x0
        u_f_prev = u_c_prev = 0.0
        ps1 = ps2 = 0.0  # zero error, zero integrator
        f_dec = 0.0  # r = xhat_c: no coupling force
        # G_ffc's sections at steady state for the constant input x0 (DC gain 1): output x0
        gs2 = (gb2 - ga2 * g_dc) * x0
        gs1 = (gb1 - ga1 * g_dc) * x0 + gs2
        x1 = g_dc * x0
        hs2 = (hb2 - ha2 * h_dc) * x1
        hs1 = (hb1 - ha1 * h_dc) * x1 + hs2
        e_i = -S1 * x0 / S0  # sigma = 0 at rest
        l1 = l2 = 0.0
        ls1 = ls2 = 0.0
        ctrl.n = 0
        ctrl.r_c = ctrl.xhat_f = ctrl.xhat_c = x0
        ctrl.xhatdot_c = ctrl.sigma = ctrl.u_pid = ctrl.u_f = ctrl.u_c = 0.0
        ctrl.u_ff = k * x0 / K_af
        ctrl.u_dec = -ctrl.u_ff

    def step(x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]:
        nonlocal n, d, dv, xc, vc, u_f_prev, u_c_prev, ps1, ps2, f_dec
        nonlocal gs1, gs2, hs1, hs2, e_i, l1, l2, ls1, ls2
        s = x_f + r + r_d + r_dd
        if s - s != 0.0:  # nan or inf in any input
            raise _bad_input(n, x_f, r, r_d, r_dd)
        n += 1
        # -- Kalman (Sec. 4.1), relative coordinates: z[n|n-1] = Az z[n-1|n-1] + Bz u[n-1]
        pd = z00 * d + z01 * dv + zb00 * u_f_prev + zb01 * u_c_prev
        pdv = z10 * d + z11 * dv + zb10 * u_f_prev + zb11 * u_c_prev
        pc = z22 * xc + z23 * vc + zb21 * u_c_prev
        pw = z33 * vc + zb31 * u_c_prev
        # z[n|n] = z[n|n-1] + Mz (y[n] - x_f[n|n-1]), x_f = d + x_c
        inn = x_f - pd - pc
        d = pd + mz0 * inn
        dv = pdv + mz1 * inn
        xc = pc + mz2 * inn
        vc = pw + mz3 * inn
        # -- tamed PID (12) on e = r - x_f
        e = r - x_f
        u_pid = pb0 * e + ps1
        ps1 = pb1 * e - pa1 * u_pid + ps2
        ps2 = pb2 * e - pa2 * u_pid
        # -- fine feedforward K_af^-1 P_f^-1 (4) and decoupling K_af^-1 P_d (6) on the estimates:
        # u_ff + u_dec = (m_f r'' + LPF[k (r - xhat_c) + c (r' - xhatdot_c)]) / K_af
        f_dec = a_dec * f_dec + kb * (r - xc) + cb * (r_d - vc)
        u_m = mK * r_dd
        u_f = u_pid + u_m + f_dec
        u_ff = u_m + cK * r_d + kK * r  # for the record: (m_f r'' + c r' + k r)/K_af
        u_dec = f_dec - u_ff + u_m  # and -(k xhat_c + c xhatdot_c)/K_af, low-passed
        if sliding_mode:
            # -- coarse reference: blend first, shape after: r_c = G_ffc((1 - alpha) r + alpha x_f)
            v = beta * r + alpha * x_f
            w = gb0 * v + gs1
            gs1 = gb1 * v - ga1 * w + gs2
            gs2 = gb2 * v - ga2 * w
            r_c = hb0 * w + hs1
            hs1 = hb1 * w - ha1 * r_c + hs2
            hs2 = hb2 * w - ha2 * r_c
            # -- SMC (Sec. 4.3) on x_a = [e_i, xhat_c, xhatdot_c, x_lpf1, x_lpf2]
            u_c = c1 * l1 + c2 * l2  # (15)
            sigma = S0 * e_i + S1 * xc + S2 * vc + S3 * l1 + S4 * l2  # (19)
            u_eq = qr * (r_c - xc) + q2 * vc + q3 * l1 + q4 * l2  # (20)
            abs_sigma = sigma if sigma >= 0.0 else -sigma
            u_a = u_eq - k_sw1 * sigma / (abs_sigma + eps) - k_sw2 * sigma  # (23), (24) smoothed
            l1, l2 = f11 * l1 + f12 * l2 + h1 * u_a, f21 * l1 + f22 * l2 + h2 * u_a  # (15), ZOH
            e_i += ts * (r_c - xc)
        else:
            # -- benchmark: master-slave r_c = x_f, lead-lag on e_c = r_c - xhat_c + feedforward
            r_c = x_f
            sigma = 0.0
            e_c = r_c - xc
            u_ll = lb0 * e_c + ls1
            ls1 = lb1 * e_c - la1 * u_ll + ls2
            ls2 = lb2 * e_c - la2 * u_ll
            u_c = u_ll + ff_coarse * r_dd
        # -- limits of the rig; the Kalman filter is fed what is applied
        if u_f > u_f_max:
            u_f = u_f_max
        elif u_f < -u_f_max:
            u_f = -u_f_max
        if u_c > u_c_max:
            u_c = u_c_max
        elif u_c < -u_c_max:
            u_c = -u_c_max
        if u_f != u_f or u_c != u_c:  # NaN passes the comparisons above (inf does not)
            raise _bad_output(n, u_f, u_c)
        u_f_prev, u_c_prev = u_f, u_c
        ctrl.n = n
        ctrl.r_c = r_c
        ctrl.sigma = sigma
        ctrl.xhat_f = d + xc
        ctrl.xhat_c = xc
        ctrl.xhatdot_c = vc
        ctrl.u_ff = u_ff
        ctrl.u_pid = u_pid
        ctrl.u_dec = u_dec
        ctrl.u_f = u_f
        ctrl.u_c = u_c
        return u_f, u_c

    return step, reset


class _Controller:
    """Common interface: ``reset(x_f0)``, ``step(x_f, r, r_d, r_dd) -> (u_f, u_c)``, recorded floats."""

    n: int
    r_c: float
    sigma: float
    xhat_f: float
    xhat_c: float
    xhatdot_c: float
    u_ff: float
    u_pid: float
    u_dec: float
    u_f: float
    u_c: float
    _sliding_mode: bool

    def __init__(self, design: Design):
        self.design = design
        step, reset = _build(self, design, self._sliding_mode)
        self.step: StepFn = step  # instance attribute: no method binding per tick
        self._reset = reset
        self.reset(0.0)

    def reset(self, x_f0: float = 0.0) -> None:
        """At rest with x_f = x_c = r = x_f0 (m): every state consistent, commands zero."""
        self._reset(x_f0)


class DSAController(_Controller):
    """Fig. 12(a): tamed PID + feedforward + decoupling on the fine actuator, SMC on the coarse one.

    ``step(x_f, r, r_d, r_dd)``: measured x_f (m), reference r, r', r'' (m, m/s, m/s^2) at tick n
    -> (u_f, u_c) in V, held over the next tick. See the module docstring for the composition.
    """

    _sliding_mode = True


class BenchmarkController(_Controller):
    """Fig. 12(b): the same fine part; master-slave lead-lag with feedforward on the coarse actuator.

    ``step(x_f, r, r_d, r_dd)`` as :class:`DSAController`; ``sigma`` stays 0 (no sliding surface).
    """

    _sliding_mode = False
