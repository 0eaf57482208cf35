"""The 20 kHz blocks (dsa_mj/control) against python-control/scipy and on the linear plant model."""

from __future__ import annotations

import math
import subprocess
import sys

import control as ct
import numpy as np
import pytest
import scipy.signal

from dsa_mj import design as D
from dsa_mj.control.dsa import BenchmarkController, DSAController
from dsa_mj.control.iir import IIRFilter
from dsa_mj.control.kalman import SteadyStateKalman
from dsa_mj.control.leadlag import LeadLag
from dsa_mj.control.pid import TamedPID
from dsa_mj.control.reference import FineOnlyController, ReferenceBenchmarkController, ReferenceDSAController
from dsa_mj.control.shaping import ShapingFilter
from dsa_mj.control.smc import SlidingModeController


@pytest.fixture(scope="module")
def d(design) -> D.Design:
    """The nominal design (tests/conftest.py), under this file's short name."""
    return design


@pytest.fixture(scope="module")
def plant(d):
    """(Ad, B0, B1) of (8) with inputs [u_f, u_c, d_c] under the ZOH switching at the command delay
    d (x[n+1] = Ad x[n] + B0 u[n] + B1 u[n-1]; d_c: force on the carriage, N), from python-control's
    ZOH of the two parts of the tick, [0, Ts - d) and [Ts - d, Ts): independent of the design's."""
    A, B, C = D.dsa_state_space(d.model)
    Bx = np.hstack([B, [[0.0], [0.0], [0.0], [1.0 / d.model.m_c]]])
    first = ct.sample_system(ct.ss(A, Bx, C, 0), d.delay_s, "zoh")  # u[n-1] over [0, d)
    rest = ct.sample_system(ct.ss(A, Bx, C, 0), d.ts - d.delay_s, "zoh")  # u[n] over [d, Ts)
    Ad = np.asarray(rest.A) @ np.asarray(first.A)
    return Ad, np.asarray(rest.B), np.asarray(rest.A) @ np.asarray(first.B)


def _min_jerk(t: float, L: float, T: float) -> tuple[float, float, float]:
    """(27) and its derivatives: r, r', r'' at t (m, m/s, m/s^2)."""
    u = min(max(t / T, 0.0), 1.0)
    r = L * (6 * u**5 - 15 * u**4 + 10 * u**3)
    if u <= 0.0 or u >= 1.0:
        return r, 0.0, 0.0
    return r, L * (30 * u**4 - 60 * u**3 + 30 * u**2) / T, L * (120 * u**3 - 180 * u**2 + 60 * u) / T**2


def _run_block(step, u: np.ndarray) -> np.ndarray:
    return np.array([step(float(v)) for v in u])


# ---------------------------------------------------------------- single blocks ---------------


@pytest.mark.parametrize("order", [1, 2, 3, 5])
def test_iir_filter_matches_lfilter(order):
    rng = np.random.default_rng(order)
    b, a = scipy.signal.butter(order, 0.1)
    b = b + rng.normal(scale=0.01, size=b.size)  # a generic numerator
    u = rng.normal(size=300)
    f = IIRFilter(b, a)
    y = scipy.signal.lfilter(b, a, u)
    # two roundings of the same recursion; a 5th-order direct form amplifies them to ~1e-12
    np.testing.assert_allclose(_run_block(f.step, u), y, rtol=0, atol=1e-10 * np.abs(y).max())
    # steady state for a constant input
    f.reset(2.0)
    y = _run_block(f.step, np.full(5, 2.0))
    np.testing.assert_allclose(y, 2.0 * f.dc_gain, rtol=1e-12)


def test_iir_filter_rejects_bad_coefficients():
    with pytest.raises(ValueError):
        IIRFilter([1.0, 2.0, 3.0], [1.0, 0.5])
    with pytest.raises(ValueError):
        IIRFilter([1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError):
        IIRFilter([1.0, 0.0], [1.0, -1.0]).reset(1.0)  # integrator: no steady state


def test_pid_block_matches_python_control_impulse_and_step(d):
    n = 400
    t = np.arange(n) * d.ts
    Cd = D.pid_discrete_tf(d.pid, d.ts)
    pid = TamedPID(d.pid)
    impulse = np.zeros(n)
    impulse[0] = 1e-9
    _, y_ref = ct.forced_response(Cd, t, impulse)
    np.testing.assert_allclose(_run_block(pid.step, impulse), y_ref, rtol=1e-9, atol=1e-12)
    pid.reset()
    _, y_step = ct.step_response(Cd, t)
    np.testing.assert_allclose(_run_block(pid.step, np.ones(n)), y_step, rtol=1e-9)


def test_leadlag_and_shaping_blocks_match_python_control(d):
    n = 2000
    t = np.arange(n) * d.ts
    ll = LeadLag(d.leadlag)
    _, y = ct.step_response(ct.tf(list(d.leadlag.num_z), list(d.leadlag.den_z), d.ts), t)
    np.testing.assert_allclose(_run_block(ll.step, np.ones(n)), y, rtol=1e-9)
    g = ShapingFilter(d.gffc)
    _, y = ct.step_response(ct.tf(list(d.gffc.num_z), list(d.gffc.den_z), d.ts), t)
    out = _run_block(g.step, np.ones(n))
    np.testing.assert_allclose(out, y, rtol=1e-7, atol=1e-9 * np.abs(y).max())
    assert out[-1] == pytest.approx(1.0, rel=1e-6)  # DC gain 1 (settled after 0.1 s)
    g.reset(0.1)
    # a DC gain of 1 is representable only to eps sum|b| / |sum b| per section (poles near z = 1)
    tol = sum(4 * np.finfo(float).eps * np.sum(np.abs(s[:3])) / abs(np.sum(s[:3])) for s in d.gffc.sos_z)
    np.testing.assert_allclose(_run_block(g.step, np.full(10, 0.1)), 0.1, rtol=tol)


def test_kalman_block_matches_the_matrix_form(d):
    kd = d.kalman
    Ad, B0, B1, M = np.array(kd.Ad), np.array(kd.B0), np.array(kd.B1), np.array(kd.M)
    assert np.any(B1 != 0.0)  # the nominal rig has the command delay
    kf = SteadyStateKalman(kd)
    kf.reset(1e-3)
    x = np.array([1e-3, 0.0, 1e-3, 0.0])
    rng = np.random.default_rng(3)
    u_prev = np.zeros(2)
    for _ in range(200):
        u = rng.normal(size=2) * 0.1
        y = 1e-3 + rng.normal() * 1e-6
        kf.step(y, u[0], u[1])
        xp = Ad @ x + B0 @ u + B1 @ u_prev
        u_prev = u
        x = xp + M * (y - xp[0])
        # the innovation y - x_f[n|n-1] is known to eps |y|; the gains M carry that into each state
        atol = 8 * np.finfo(float).eps * abs(y) * (1 + np.abs(M))
        assert np.all(np.abs(np.array([kf.xf, kf.vf, kf.xc, kf.vc]) - x) <= atol + 1e-12 * np.abs(x))


def test_kalman_estimates_converge_on_the_model(d, plant):
    # noise-free linear plant with the command delay, estimator started 50 um wrong on x_c: error
    # decays (stable, unbiased: the filter's model of the delayed hold is the plant's)
    Ad, B0, B1 = plant
    kf = SteadyStateKalman(d.kalman)
    kf.reset(0.0, x_c0=50e-6)
    x = np.zeros(4)
    u = u_prev = np.zeros(2)
    for n in range(1000):
        kf.step(x[0], u[0], u[1])
        u_prev, u = u, np.array([0.05 * math.sin(n * 0.01), 0.2 * math.cos(n * 0.003)])
        x = Ad @ x + B0 @ np.array([u[0], u[1], 0.0]) + B1 @ np.array([u_prev[0], u_prev[1], 0.0])
    kf.step(x[0], u[0], u[1])  # x[n|n] for the last state
    assert abs(kf.xc - x[2]) < 1e-15 and abs(kf.vc - x[3]) < 1e-12
    assert abs(kf.xf - x[0]) < 1e-15


def test_smc_block_implements_19_20_24(d):
    sd = d.smc
    aug = D.augmented_model(d.model, d.params)
    S = np.array(sd.S)
    smc = SlidingModeController(sd)
    smc.reset(0.02)
    rng = np.random.default_rng(5)
    for _ in range(50):
        x_a = np.array([smc.e_i, 0.0, 0.0, smc.x_lpf1, smc.x_lpf2])
        x_a[1:3] = [0.02 + rng.normal() * 1e-5, rng.normal() * 1e-3]
        r_c = 0.02 + rng.normal() * 1e-5
        u_c = smc.step(r_c, x_a[1], x_a[2])
        sigma = S @ x_a
        u_eq = -(S @ aug.A_a @ x_a + S[0] * r_c) / (S @ aug.B_au).item()  # (20)
        u_sw = D.switching_control(sigma, sd.k_sw1_V, sd.k_sw2, sd.eps)
        assert smc.sigma == pytest.approx(sigma, rel=1e-9, abs=1e-9)
        assert smc.u_eq == pytest.approx(u_eq, rel=1e-9, abs=1e-12)
        assert smc.u_a == pytest.approx(u_eq + u_sw, rel=1e-9, abs=1e-12)
        assert u_c == pytest.approx((aug.C_lpf @ x_a[3:]).item(), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_smc_holds_the_sliding_mode_on_model_17(d, fraction):
    # discrete SMC + the exact ZOH of the coarse model (13) with a friction step of fraction x d_c_max:
    # sigma stays in the boundary layer (at the worst friction it settles on its edge, where (26)
    # holds with equality), and x_c returns to r_c (integral action) with u_c balancing the friction
    sd = d.smc
    m = d.model
    smc = SlidingModeController(sd)
    smc.reset(0.0)
    Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0, 0.0], [m.K_ac / m.m_c, 1.0 / m.m_c]])
    sysd = ct.sample_system(ct.ss(Ac, B, np.eye(2), 0), d.ts, "zoh")
    Ad, Bd = np.asarray(sysd.A), np.asarray(sysd.B)
    x = np.zeros(2)
    d_c = -fraction * sd.d_c_max_N
    sig = []
    for n in range(8000):
        u_c = smc.step(0.0, x[0], x[1])
        x = Ad @ x + Bd @ np.array([u_c, d_c if n >= 100 else 0.0])
        sig.append(smc.sigma)
    sig = np.abs(sig)
    assert sig.max() <= sd.boundary_layer * (1 + 1e-4)
    if fraction == 1.0:
        assert sig[-1] == pytest.approx(sd.boundary_layer, rel=1e-4)
    assert abs(x[0]) < 1e-6 and abs(x[1]) < 1e-5
    assert smc.u_c == pytest.approx(-d_c / m.K_ac, rel=1e-3)


# ---------------------------------------------------------------- compositions ----------------


def _sequence(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for i in range(n):
        r, r_d, r_dd = _min_jerk(i * 5e-5, 2e-3, 0.04)
        yield r + rng.normal() * 2e-9, r, r_d, r_dd


@pytest.fixture(scope="module")
def d0(d, params) -> D.Design:
    """The nominal design for a rig without the command delay (delay_ticks = 0)."""
    from dataclasses import replace
    return D.make_design(params=replace(params, delay_ticks=0.0))


def test_fused_kalman_holds_the_delayed_hold_and_is_todays_filter_without_it(d, d0):
    """The fused coefficients: B1z = T B1 (the u[n-2] slots), nonzero with the delay; without it
    exactly zero and B0z = T Bd, so every prediction sum is the d = 0 filter's plus exact zeros."""
    from dsa_mj.control.fused import CtrlCoef, coefficients

    T = np.array([[1.0, 0, -1, 0], [0, 1, 0, -1], [0, 0, 1, 0], [0, 0, 0, 1]])
    slots = {"D00": (0, 0), "D01": (0, 1), "D10": (1, 0), "D11": (1, 1), "D21": (2, 1), "D31": (3, 1)}
    for design, delayed in ((d, True), (d0, False)):
        c = coefficients(design, sliding_mode=True)
        B0z, B1z = T @ np.array(design.kalman.B0), T @ np.array(design.kalman.B1)
        for name, (i, j) in slots.items():
            assert c[CtrlCoef[f"KF_{name}"]] == pytest.approx(B1z[i, j], rel=1e-12, abs=1e-300)
            assert c[CtrlCoef[f"KF_B{name[1:]}"]] == pytest.approx(B0z[i, j], rel=1e-12, abs=1e-300)
        d_slots = np.array([c[CtrlCoef[f"KF_{name}"]] for name in slots])
        assert np.all(d_slots != 0.0) if delayed else np.all(d_slots == 0.0)
    np.testing.assert_array_equal(np.array(d0.kalman.B0), np.array(d.kalman.Bd))


@pytest.mark.parametrize("delayed", [True, False])
@pytest.mark.parametrize(("fast", "ref"), [(DSAController, ReferenceDSAController),
                                          (BenchmarkController, ReferenceBenchmarkController)])
def test_fused_controller_agrees_with_the_block_reference(d, d0, fast, ref, delayed):
    d = d if delayed else d0
    # same difference equations, different rounding (the fused Kalman filter runs in x_f - x_c):
    # eps-level differences, amplified by the Kalman gains (M_3 Ts ~ 7) and the coarse double
    # integrator, stay below 1e-10 of the largest term each signal is computed from (measured: 2e-12);
    # a wrong coefficient, sign or index gives differences of order 1
    x0 = 0.01
    a, b = fast(d), ref(d)
    for c in (a, b):
        c.reset(x0)
    m, sd = d.model, d.smc
    volts = m.k * x0 / m.K_af  # the feedforward and decoupling terms that cancel at rest
    scale = {"r_c": x0, "xhat_f": x0, "xhat_c": x0, "xhatdot_c": d.kalman.M[3] * x0,
             "sigma": abs(sd.S[1]) * x0, "u_ff": volts, "u_dec": volts, "u_pid": 1.0,
             "u_f": volts, "u_c": abs(sd.ueq_r) * x0}
    worst = dict.fromkeys(scale, 0.0)
    for x_f, r, r_d, r_dd in _sequence(1500, 7):
        a.step(x_f + x0, r + x0, r_d, r_dd)
        b.step(x_f + x0, r + x0, r_d, r_dd)
        for name, s in scale.items():
            worst[name] = max(worst[name], abs(getattr(a, name) - getattr(b, name)) / s)
    assert max(worst.values()) < 1e-10, worst
    assert a.n == b.n == 1500


@pytest.mark.parametrize("cls", [DSAController, BenchmarkController, ReferenceDSAController])
def test_non_finite_input_raises(d, cls):
    c = cls(d)
    for bad in (math.nan, math.inf, -math.inf):
        for i in range(4):
            args = [0.0, 0.0, 0.0, 0.0]
            args[i] = bad
            with pytest.raises(ValueError, match="not finite"):
                c.step(*args)
    with pytest.raises(ValueError, match="finite"):
        c.reset(math.nan)
    assert c.step(0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)  # still usable


@pytest.mark.parametrize("cls", [DSAController, BenchmarkController])
def test_at_rest_after_reset_commands_are_zero(d, cls):
    c = cls(d)
    x0 = 0.0731
    c.reset(x0)
    for _ in range(200):
        u_f, u_c = c.step(x0, x0, 0.0, 0.0)
        # k x0 / K_af ~ 120 V of feedforward and decoupling cancel; what is left is rounding
        assert abs(u_f) < 1e-9 and abs(u_c) < 1e-9
    assert c.r_c == pytest.approx(x0, abs=1e-12) and abs(c.sigma) < 1e-6
    assert c.xhat_c == pytest.approx(x0, abs=1e-12)


def test_commands_are_limited_and_finite(d):
    c = DSAController(d)
    u_f, u_c = c.step(1e-3, 0.0, 0.0, 0.0)  # 1 mm error: the PID asks for thousands of volts
    assert abs(u_f) == d.u_f_max
    for _ in range(2000):
        u_f, u_c = c.step(0.0, 0.05, 0.0, 0.0)
        assert abs(u_f) <= d.u_f_max and abs(u_c) <= d.u_c_max
        assert math.isfinite(u_f) and math.isfinite(u_c)


def test_control_package_does_not_import_mujoco():
    code = ("import importlib, pkgutil, sys, dsa_mj.control as p; "
            "[importlib.import_module(f'dsa_mj.control.{m.name}') "
            "for m in pkgutil.iter_modules(p.__path__)]; "
            "print(len(sys.modules), 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n_modules, has_mujoco = out.stdout.split()
    assert has_mujoco == "False" and int(n_modules) > 10


@pytest.mark.parametrize(("cls", "max_rel"), [(DSAController, 0.5e-3), (BenchmarkController, 1e-3)])
def test_closed_loop_on_the_linear_model_tracks_and_holds(d, plant, cls, max_rel):
    # (8) under the delayed ZOH with a constant friction step on the carriage; a 2 mm minimum-jerk
    # move in 40 ms (0.094 m/s peak, 7 m/s^2), then 110 ms at rest. x_f must follow r and hold there.
    Ad, B0, B1 = plant
    c = cls(d)
    c.reset(0.0)
    x = np.zeros(4)
    u_prev = np.zeros(3)
    n_move, n_total = 800, 3000
    err, rel = [], []
    for n in range(n_total):
        r, r_d, r_dd = _min_jerk(n * d.ts, 2e-3, n_move * d.ts)
        err.append(r - x[0])
        rel.append(x[0] - x[2])
        u_f, u_c = c.step(float(x[0]), r, r_d, r_dd)
        d_c = -19.0 if n >= 10 else 0.0  # friction against the motion, from 0.5 ms on
        u = np.array([u_f, u_c, d_c])
        x = Ad @ x + B0 @ u + B1 @ u_prev
        u_prev = u
    err, rel = np.abs(err), np.abs(rel)
    assert err.max() < 100e-9  # tracking in motion: the paper's < +-100 nm (Fig. 13), here at 7 m/s^2
    assert err[-200:].max() < 0.25e-9  # holds at rest: a fifth of the 1.25 nm interferometer step
    # inside the +-1 mm stroke; the lead-lag's finite static stiffness (Sec. 4.5) needs more of it
    assert rel.max() < max_rel
    # the Kalman filter sees the carriage from x_f alone; the unmodelled friction force biases it
    # (docs/design.md §6: < 1 um static)
    c.step(float(x[0]), *_min_jerk(n_total * d.ts, 2e-3, n_move * d.ts))
    assert abs(c.xhat_c - x[2]) < 1e-6


def test_implemented_fine_loop_model_is_the_runtime(d):
    # the state-space model of the fine part used for the loop analysis (design.DecouplingDesign)
    # gives the same u_f as the runtime's fine part (r = 0, u_c = 0); the fused DSAController
    # agrees with the same blocks tick by tick (test_fused_controller_agrees_with_the_block_reference)
    K = D.implemented_fine_controller(d.model, d.pid, d.kalman, d.decoupling.lpf_hz, d.ts)
    rng = np.random.default_rng(11)
    y = rng.normal(size=600) * 1e-9
    _, u_model = ct.forced_response(K, np.arange(y.size) * d.ts, y)
    fine = FineOnlyController(d)
    fine.reset(0.0)
    u_runtime = [fine.step(float(yn))[0] for yn in y]
    np.testing.assert_allclose(u_runtime, np.ravel(u_model), rtol=1e-7, atol=1e-9 * np.abs(u_runtime).max())


def test_decoupling_low_pass_restores_the_pid_margin(d):
    dc = d.decoupling
    pid_only = d.pid.peak_sensitivity_sampled_db
    assert dc.peak_sensitivity_unfiltered_db > pid_only + 3.0  # the raw path's cost
    assert dc.peak_sensitivity_db < pid_only + 1.0
    assert dc.sensitivity_db_40hz < -60.0 and dc.sensitivity_db_80hz < -40.0  # the paper's bounds hold
