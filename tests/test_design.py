"""Design checks against closed forms and independent computations (dsa_mj/design/)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import control as ct
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal

from dsa_mj import design as D
from dsa_mj.design.params import DesignParams, NominalModel
from dsa_mj.params import RigParams

TWO_PI = 2 * math.pi


@pytest.fixture(scope="module")
def rig(params) -> RigParams:
    """The nominal rig's parameters (tests/conftest.py)."""
    return params


@pytest.fixture(scope="module")
def d(design) -> D.Design:
    """The nominal design (tests/conftest.py)."""
    return design


def _polyval_tf(num, den, s):
    return np.polyval(num, s) / np.polyval(den, s)


def _pid_by_hand(p: DesignParams, s: complex) -> complex:
    """(12) evaluated directly from the paper's zero-pole-gain form."""
    z1, z2 = (TWO_PI * f for f in p.pid_zeros_hz)
    return p.pid_gain * (s + z1) * (s + z2) / (s * (s + TWO_PI * p.pid_pole_hz))


def _fine_by_hand(m: NominalModel, s: complex) -> complex:
    return m.K_af / (m.m_f * s * s + m.c * s + m.k)


# ---------------------------------------------------------------- fine loop (12) -------------


def test_fine_loop_meets_the_paper(d):
    # Sec. 4.2, docs/design.md §6: crossover 1 kHz +-2 %, PM 48 +-1 deg,|S| < -60 dB at 40, < -40 dB at 80 Hz
    p = d.pid
    assert abs(p.crossover_hz - 1000.0) <= 20.0
    assert abs(p.phase_margin_deg - 48.0) <= 1.0
    assert p.sensitivity_db_40hz < -60.0
    assert p.sensitivity_db_80hz < -40.0


def test_crossover_and_margin_from_the_formula(d):
    # independent of python-control: |C P| = 1 at the reported crossover, PM = 180 + arg(C P)
    s = 1j * TWO_PI * d.pid.crossover_hz
    L = _pid_by_hand(d.params, s) * _fine_by_hand(d.model, s)
    assert abs(L) == pytest.approx(1.0, rel=1e-6)
    assert 180.0 + math.degrees(np.angle(L)) == pytest.approx(d.pid.phase_margin_deg, abs=1e-4)
    for f, s_db in zip(D.SENSITIVITY_CHECK_HZ, (d.pid.sensitivity_db_40hz, d.pid.sensitivity_db_80hz),
                       strict=True):
        sj = 1j * TWO_PI * f
        S = 1 / (1 + _pid_by_hand(d.params, sj) * _fine_by_hand(d.model, sj))
        assert 20 * math.log10(abs(S)) == pytest.approx(s_db, abs=1e-6)


def test_tustin_pid_equals_the_warped_continuous_pid(d):
    # Tustin prewarped at w0: C_d(e^{jwT}) = C(j w'), w' = w0 tan(wT/2)/tan(w0 T/2), at every w
    T, w0 = d.ts, TWO_PI * d.pid.prewarp_hz
    for f in (1.0, 40.0, 300.0, d.pid.prewarp_hz, 5000.0):
        w = TWO_PI * f
        z = np.exp(1j * w * T)
        Cd = _polyval_tf(d.pid.b, d.pid.a, z)
        w_warped = w0 * math.tan(w * T / 2) / math.tan(w0 * T / 2)
        assert Cd == pytest.approx(_pid_by_hand(d.params, 1j * w_warped), rel=1e-9)
    # exact at the prewarp frequency; integrator kept at z = 1
    assert np.polyval(d.pid.a, 1.0) == pytest.approx(0.0, abs=1e-12)


def test_sampled_margin_is_the_continuous_one_less_hold_delay_and_coil_lag(d, rig):
    # ZOH ~ a Ts/2 delay, the command delay d; coil lag atan(w tau); Tustin is exact at the
    # crossover -> closed-form estimate
    fc = d.pid.crossover_hz
    assert d.delay_s == rig.delay_s > 0.0
    hold_and_delay = 360.0 * fc * (d.ts / 2 + d.delay_s)
    lost = hold_and_delay + math.degrees(math.atan(TWO_PI * fc * rig.fine.tau_coil_s))
    assert d.pid.phase_margin_sampled_deg == pytest.approx(d.pid.phase_margin_deg - lost, abs=0.5)
    assert d.pid.phase_margin_sampled_no_coil_deg == pytest.approx(d.pid.phase_margin_deg - hold_and_delay,
                                                                   abs=0.5)
    assert d.pid.gain_margin_sampled_db > 6.0


def test_the_delay_costs_360_fc_d_degrees_of_phase_margin(d):
    """The exact fractional-delay hold against its closed form: at the crossover f_c the delayed hold
    is e^{-j 2 pi f d} times the hold without it, up to what the hold's slower sampling of u changes:
    |P_d/P| - 1 = 1.2e-4 there (the crossover moves by 6 mHz) and its phase differs from the pure
    delay's by 0.013 deg; so the phase margin falls by 360 f_c d to within 0.05 deg."""
    p, ll = d.pid, d.leadlag
    assert p.delay_s == ll.delay_s == d.delay_s
    fc = p.crossover_sampled_no_delay_hz
    assert p.crossover_sampled_hz == pytest.approx(fc, rel=1e-4)
    assert p.phase_margin_sampled_no_delay_deg - p.phase_margin_sampled_deg == pytest.approx(
        360.0 * fc * d.delay_s, abs=0.05)
    assert p.gain_margin_sampled_db < p.gain_margin_sampled_no_delay_db  # the phase crosses -180 sooner
    assert p.gain_margin_sampled_hz < p.gain_margin_sampled_no_delay_hz
    f_ll = ll.crossover_sampled_no_delay_hz
    assert ll.phase_margin_sampled_no_delay_deg - ll.phase_margin_sampled_deg == pytest.approx(
        360.0 * f_ll * d.delay_s, abs=0.05)
    # the plant model itself: e^{-j w d} times the hold, to the size above, at 100 Hz .. 1 kHz
    f = np.array([100.0, 300.0, 1000.0])
    P = D.fine_plant_tf(d.model, p.tau_coil_s)
    ratio = D.freq_response(D.sample_with_delay(P, d.ts, d.delay_s), f) / D.freq_response(
        D.sample_with_delay(P, d.ts, 0.0), f)
    np.testing.assert_allclose(np.abs(ratio), 1.0, atol=2e-4)
    np.testing.assert_allclose(np.angle(ratio), -TWO_PI * f * d.delay_s, atol=math.radians(0.02))


def test_without_the_delay_the_design_is_the_d0_design(d, rig):
    """delay_ticks = 0: the sampled figures are the no-delay ones, bit for bit, and they are the
    delayed design's no-delay figures; the Kalman model has B1 = 0, B0 = python-control's ZOH."""
    d0 = D.make_design(params=replace(rig, delay_ticks=0.0))
    p, p0 = d.pid, d0.pid
    assert d0.delay_s == 0.0 and p0.delay_s == 0.0
    assert (p0.crossover_sampled_hz, p0.phase_margin_sampled_deg, p0.gain_margin_sampled_db,
            p0.gain_margin_sampled_hz, p0.peak_sensitivity_sampled_db) == (
        p0.crossover_sampled_no_delay_hz, p0.phase_margin_sampled_no_delay_deg,
        p0.gain_margin_sampled_no_delay_db, p0.gain_margin_sampled_no_delay_hz,
        p0.peak_sensitivity_sampled_no_delay_db)
    assert (p0.crossover_sampled_no_delay_hz, p0.phase_margin_sampled_no_delay_deg,
            p0.gain_margin_sampled_no_delay_db) == (p.crossover_sampled_no_delay_hz,
                                                    p.phase_margin_sampled_no_delay_deg,
                                                    p.gain_margin_sampled_no_delay_db)
    assert d0.leadlag.phase_margin_sampled_deg == d.leadlag.phase_margin_sampled_no_delay_deg
    A, B, C = D.dsa_state_space(d.model)
    Bd = np.asarray(ct.sample_system(ct.ss(A, B, C, 0), d.ts, "zoh").B)
    k0 = d0.kalman
    np.testing.assert_array_equal(np.array(k0.B0), Bd)
    np.testing.assert_array_equal(np.array(k0.B1), 0.0)
    np.testing.assert_array_equal(np.array(k0.Bd), np.array(d.kalman.Bd))


def test_kalman_gain_with_the_delay_is_the_gain_without(d, rig):
    """u[n-1] is known exactly: the augmented model's Riccati solution has a zero u-block and the same
    x-block, so M does not depend on d (the augmented DARE, solved, agrees to 1e-10)."""
    k, k0 = d.kalman, D.make_design(params=replace(rig, delay_ticks=0.0)).kalman
    np.testing.assert_allclose(k.M, k0.M, rtol=1e-10)
    np.testing.assert_allclose(k.P, k0.P, rtol=1e-8)
    # the delayed hold's two parts add up to the hold (B0 + B1 = Bd), u_f does not reach x_c
    np.testing.assert_allclose(np.array(k.B0) + np.array(k.B1), k.Bd, rtol=1e-12, atol=1e-20)
    assert np.array(k.B1)[2, 0] == np.array(k.B1)[3, 0] == 0.0


# ---------------------------------------------------------------- observer (8)-(11) ----------


def test_observability_determinant_is_k2_over_mf2(d):
    m = d.model
    assert d.observability_det == pytest.approx((m.k / m.m_f) ** 2, rel=1e-9)
    for k, c in ((1.0, 0.0), (420.0, 1.0), (0.5, 3.5e-2)):
        mm = replace(m, k=k, c=c)
        assert D.observability_determinant(mm) == pytest.approx((k / m.m_f) ** 2, rel=1e-9)


def test_zero_stiffness_is_unobservable(d):
    mm = replace(d.model, k=0.0)
    A, _, C = D.dsa_state_space(mm)
    assert D.observability_determinant(mm) == 0.0
    assert np.linalg.matrix_rank(ct.obsv(A, C)) < 4


def test_observability_determinant_symbolically():
    sympy = pytest.importorskip("sympy")
    k, c, m = sympy.symbols("k c m_f", positive=True)
    A = sympy.Matrix([[0, 1, 0, 0], [-k / m, -c / m, k / m, c / m], [0, 0, 0, 1], [0, 0, 0, 0]])
    C = sympy.Matrix([[1, 0, 0, 0]])
    Uo = sympy.Matrix.vstack(C, C * A, C * A**2, C * A**3)
    assert sympy.simplify(Uo.det() - k**2 / m**2) == 0  # (10), same sign as the paper


def test_zoh_of_the_model_matches_closed_forms(d):
    kd, m, T = d.kalman, d.model, d.ts
    Ad, Bd = np.array(kd.Ad), np.array(kd.Bd)
    # coarse double integrator: [[1, T], [0, 1]], B = K_ac/m_c [T^2/2, T]
    np.testing.assert_allclose(Ad[2:, 2:], [[1.0, T], [0.0, 1.0]], rtol=1e-12, atol=1e-15)
    b = m.K_ac / m.m_c
    np.testing.assert_allclose(Bd[2:, 1], [b * T**2 / 2, b * T], rtol=1e-9)
    # fine oscillator in relative coordinates d = x_f - x_c: e^{A_r T} by Sylvester's formula
    Ar = np.array([[0.0, 1.0], [-m.k / m.m_f, -m.c / m.m_f]])
    l1, l2 = np.linalg.eigvals(Ar)
    e1, e2 = np.exp(l1 * T), np.exp(l2 * T)
    E = ((l1 * e2 - l2 * e1) * np.eye(2) + (e1 - e2) * Ar) / (l1 - l2)
    Tm = np.array([[1.0, 0, -1, 0], [0, 1, 0, -1], [0, 0, 1, 0], [0, 0, 0, 1]])
    Az = Tm @ Ad @ np.linalg.inv(Tm)
    np.testing.assert_allclose(Az[:2, :2], E.real, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Az[:2, 2:], 0.0, atol=1e-12)


def test_van_loan_matches_quadrature(d):
    m, p = d.model, d.params
    A, B, _ = D.dsa_state_space(m)
    Q = np.diag([p.kalman_q1_V2, p.kalman_q2_V2])
    # Gauss-Legendre quadrature (the integrand is smooth on [0, Ts]: |eig A| Ts < 0.02)
    nodes, weights = np.polynomial.legendre.leggauss(12)
    t = 0.5 * d.ts * (nodes + 1.0)
    integral = sum(0.5 * d.ts * w * sla.expm(A * ti) @ B @ Q @ B.T @ sla.expm(A.T * ti)
                   for ti, w in zip(t, weights, strict=True))
    Qd = np.array(d.kalman.Qd)
    np.testing.assert_allclose(Qd, integral, rtol=1e-7, atol=1e-12 * np.abs(integral).max())
    assert d.kalman.Rd == pytest.approx(p.kalman_n_m2 / d.ts)


def test_kalman_gain_solves_the_riccati_recursion(d):
    # an independent solution: iterate the (standard-form) Riccati recursion by hand from P0 = I
    kd = d.kalman
    Ad, C, Qd, Rd = np.array(kd.Ad), np.array(kd.C).reshape(1, 4), np.array(kd.Qd), kd.Rd
    P = np.eye(4)
    for _ in range(3000):
        P = Ad @ (P - P @ C.T @ C @ P / ((C @ P @ C.T).item() + Rd)) @ Ad.T + Qd
    M = (P @ C.T).ravel() / ((C @ P @ C.T).item() + Rd)
    np.testing.assert_allclose(kd.M, M, rtol=1e-9)
    np.testing.assert_allclose(kd.L, Ad @ M, rtol=1e-9)
    # the error dynamics of the current-estimate filter are stable
    z = np.linalg.eigvals((np.eye(4) - np.outer(kd.M, C)) @ Ad)
    assert np.all(np.abs(z) < 1.0)


def test_time_varying_filterpy_filter_converges_to_the_gain(d):
    K = D.kalman_gain_filterpy(d.kalman, n_steps=2000)
    np.testing.assert_allclose(K, d.kalman.M, rtol=1e-9)


# ---------------------------------------------------------------- SMC (13)-(26) ---------------


def test_switching_bound_26(d, rig):
    p, m = d.params, d.model
    # (26) by hand: S B_ad = S_2/m_c, S B_au = S_3 B_lpf1 + S_4 B_lpf2
    bound = (p.S[2] / m.m_c) / (p.S[3] * p.lpf_B[0] + p.S[4] * p.lpf_B[1]) * rig.friction.max_N
    assert d.smc.bound_V == pytest.approx(abs(bound), rel=1e-12)
    assert d.smc.bound_V == pytest.approx(1.27, rel=0.01)  # docs/design.md §3: "1.27 V for the paper's S"


def test_equivalent_control_keeps_sigma_constant(d):
    aug = D.augmented_model(d.model, d.params)
    S = np.array(d.smc.S)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=5) * np.array([1e-4, 0.1, 0.3, 1.0, 1.0])
        r_c = rng.normal() * 0.1
        u_eq = np.dot(d.smc.ueq_x, x) + d.smc.ueq_r * r_c  # (20) as the runtime holds it
        xdot = aug.A_a @ x + aug.B_au.ravel() * u_eq + aug.B_ar.ravel() * r_c  # (17), d_c = 0
        scale = np.sum(np.abs(S * (aug.A_a @ x))) + abs(S[0] * r_c)
        assert abs(S @ xdot) <= 1e-12 * scale


def test_sliding_condition_25_outside_the_boundary_layer(d):
    # sigma' = S B_au u_sw(sigma) + S B_ad d_c with u_a = u_eq + u_sw, for all |d_c| <= d_c_max
    smc = d.smc
    layer = smc.boundary_layer
    sigmas = np.concatenate([np.linspace(1.0001, 50, 200), [1e3, 1e5]]) * layer
    sigmas = np.concatenate([sigmas, -sigmas])
    dists = np.linspace(-smc.d_c_max_N, smc.d_c_max_N, 81)
    sg, dc = np.meshgrid(sigmas, dists)
    u_sw = D.switching_control(sg, smc.k_sw1_V, smc.k_sw2, smc.eps)
    sigma_dot = smc.SB_au * u_sw + smc.SB_ad * dc
    assert np.all(sg * sigma_dot < 0.0)
    # and the layer is tight: just inside it, the worst disturbance wins
    inside = 0.99 * layer
    u_in = D.switching_control(inside, smc.k_sw1_V, smc.k_sw2, smc.eps)
    assert smc.SB_au * u_in + abs(smc.SB_ad) * smc.d_c_max_N > 0.0
    # in the layer the smoothed relay is linear with the designed decay rate
    slope = -(D.switching_control(1e-9, smc.k_sw1_V, smc.k_sw2, smc.eps) / 1e-9)
    assert slope * smc.SB_au == pytest.approx(TWO_PI * smc.layer_bandwidth_hz, rel=1e-6)


def test_sliding_dynamics_poles_and_reduction(d):
    aug = D.augmented_model(d.model, d.params)
    A_s, B_s = D.sliding_dynamics(aug, d.smc.S)
    eig = np.linalg.eigvals(A_s)
    zero = eig[np.argmin(np.abs(eig))]
    assert abs(zero) < 1e-6 * np.max(np.abs(eig))  # sigma itself: S A_s = 0
    np.testing.assert_allclose(np.array(d.smc.S) @ A_s, 0.0, atol=1e-9 * np.abs(A_s).max())
    others = np.sort_complex(np.delete(eig, np.argmin(np.abs(eig))) / TWO_PI)
    reported = np.sort_complex(np.array([complex(a, b) for a, b in d.smc.poles_hz]))
    np.testing.assert_allclose(reported, others, rtol=1e-9)
    # r_c -> x_c of the 5-state (21) (x_c output) equals the reduced model at any frequency
    T = D.sliding_tf(aug, d.smc.S)
    for f in (0.5, 5.0, 15.0, 60.0):
        s = 1j * TWO_PI * f
        full = (np.array([[0, 1.0, 0, 0, 0]]) @ np.linalg.solve(s * np.eye(5) - A_s, B_s)).item()
        assert complex(T(s)) == pytest.approx(full, rel=1e-8)
        assert 1.0 / np.polyval(d.smc.sliding_den[::-1], s) == pytest.approx(full, rel=1e-8)


def test_sliding_dynamics_attenuate_from_about_15_hz(d):
    # Sec. 4.3: "starts to attenuate at around 15 Hz"; integral action: DC gain 1
    assert d.smc.sliding_den[0] == pytest.approx(1.0)
    assert 10.0 <= d.smc.unity_gain_hz <= 20.0
    assert 10.0 <= d.smc.peak_hz <= 20.0


# ---------------------------------------------------------------- G_ffc, lead-lag -------------


def test_gffc_inverts_the_sliding_dynamics_to_order_m(d):
    T = ct.tf([1.0], list(d.smc.sliding_den[::-1]))
    G = ct.tf(list(d.gffc.num_s), list(d.gffc.den_s))
    m = d.gffc.order

    def err(f):
        return abs(1 - complex((T * G)(1j * TWO_PI * f)))

    # 1 - T G_ffc = O(s^(m+1)): halving the frequency divides the error by 2^(m+1)
    assert err(0.2) / err(0.1) == pytest.approx(2 ** (m + 1), rel=0.02)
    assert complex(G(0)) == pytest.approx(1.0)
    f = np.linspace(0.01, d.gffc.band_hz, 300)
    assert max(err(x) for x in f) == pytest.approx(d.gffc.max_error_to_band, rel=1e-3)
    assert d.gffc.max_error_to_band < 0.25
    # the sections the runtime uses are the Tustin map: G_d(e^{jwT}) = G(j (2/T) tan(wT/2))
    sos = np.array(d.gffc.sos_z)
    for f in (0.0, 1.0, 15.0, 200.0, 3000.0):
        _, h = scipy.signal.sosfreqz(sos, worN=[f], fs=d.fs)
        s = 1j * (2 / d.ts) * math.tan(math.pi * f * d.ts)
        assert complex(h[0]) == pytest.approx(_polyval_tf(d.gffc.num_s, d.gffc.den_s, s), rel=1e-9)
    for sec in sos:  # each section has DC gain 1 and stable poles
        assert sum(sec[:3]) / sum(sec[3:]) == pytest.approx(1.0, rel=1e-10)
        assert np.all(np.abs(np.roots(sec[3:])) < 1.0)


def test_leadlag_crossover_and_margin(d):
    ll, m = d.leadlag, d.model
    s = 1j * TWO_PI * d.params.leadlag_crossover_hz
    L = _polyval_tf(ll.num_s, ll.den_s, s) * m.K_ac / (m.m_c * s * s)
    assert abs(L) == pytest.approx(1.0, rel=1e-9)
    assert ll.crossover_hz == pytest.approx(d.params.leadlag_crossover_hz, rel=1e-6)
    assert 180 + math.degrees(np.angle(L)) == pytest.approx(ll.phase_margin_deg, abs=1e-4)
    assert 40.0 < ll.phase_margin_deg < 60.0
    Tll = D.leadlag_complementary_sensitivity(m, ll)
    assert complex(Tll(0)) == pytest.approx(1.0, rel=1e-6)


# ---------------------------------------------------------------- Design object ---------------


def test_make_design_is_cached_and_validates():
    assert D.make_design() is D.make_design()
    with pytest.raises(ValueError, match="fs"):
        D.make_design(fs=-1.0)
    with pytest.raises(ValueError, match="alpha"):
        D.make_design(design=DesignParams(alpha=1.5))
    with pytest.raises(ValueError, match="m_f"):
        D.make_design(model=replace(NominalModel.from_rig(RigParams.default()), m_f=0.0))


def test_print_design_json_is_complete(capsys):
    D.print_design(as_json=True)
    out = json.loads(capsys.readouterr().out)
    for key in ("pid", "kalman", "smc", "gffc", "leadlag"):
        assert key in out
    assert len(out["pid"]["b"]) == 3 and len(out["kalman"]["M"]) == 4
    assert out["smc"]["k_sw1_V"] > out["smc"]["bound_V"]
    D.print_design(as_json=False)
    assert "tamed PID" in capsys.readouterr().out
