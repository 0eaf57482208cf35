"""The light rig's kernel (dsa_mj/sim/linear_rig.py): the delayed ZOH against closed forms and
scipy's continuous simulation, the kernel against LinearRig.step, the noise stream's statistics."""

import numpy as np
import pytest
from scipy import signal, stats

from dsa_mj.params import RigParams
from dsa_mj.sim.linear_rig import LinearRig, LinearState, delayed_zoh, linear_step, rng_state, standard_normal

RIG = RigParams.default()
NO_DELAY = RIG.updated({"delay_ticks": 0.0})


def _continuous(rig: RigParams) -> tuple[np.ndarray, np.ndarray]:
    f, co = rig.fine, rig.coarse
    m_f, m_c, k, c, K_af = f.m_f_kg, co.m_c_kg, f.k_N_per_m, f.c_N_s_per_m, f.K_af_N_per_V
    A = np.array([[0, 1, 0, 0], [-k / m_f, -c / m_f, k / m_f, c / m_f], [0, 0, 0, 1],
                  [k / m_c, c / m_c, -k / m_c, -c / m_c]], dtype=float)
    B = np.array([[0, 0], [K_af / m_f, 0], [0, 0], [-K_af / m_c, 1 / m_c]], dtype=float)
    return A, B


def test_the_default_rig_has_the_half_tick_delay():
    assert RIG.delay_s == pytest.approx(RIG.ts_s / 2, rel=1e-12) and RIG.delay_s > 0


def test_no_delay_is_todays_zoh_exactly_and_the_delay_splits_it():
    A, B = _continuous(RIG)
    Ad_ref, Bd_ref, *_ = signal.cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), RIG.ts_s, "zoh")
    Ad, B0, B1 = delayed_zoh(A, B, RIG.ts_s, 0.0)
    assert np.array_equal(Ad, Ad_ref) and np.array_equal(B0, Bd_ref) and not B1.any()
    Ad, B0, B1 = delayed_zoh(A, B, RIG.ts_s, RIG.ts_s / 2)
    assert np.array_equal(Ad, Ad_ref)
    np.testing.assert_allclose(B0 + B1, Bd_ref, rtol=1e-12, atol=1e-14 * np.abs(Bd_ref).max())
    assert np.abs(B1).max() > 0.1 * np.abs(B0).max()  # the delay moves a real share of the input
    rig_m = LinearRig(NO_DELAY).discrete_model
    assert np.array_equal(rig_m[0], Ad_ref) and np.array_equal(rig_m[1], Bd_ref) and not rig_m[2].any()
    with pytest.raises(ValueError, match="command delay"):
        delayed_zoh(A, B, RIG.ts_s, RIG.ts_s)


def test_free_masses_move_a_delay_late():
    """k = c = 0, constant forces from tick 0: x = F (t - d)^2 / (2 m) exactly at the ticks."""
    rig = RIG.updated({"fine": {"k_N_per_m": 0.0, "c_N_s_per_m": 0.0}})
    lr = LinearRig(rig, noise=False)
    u_f, u_c, n = 0.02, 0.1, 200
    for _ in range(n):
        lr.step(u_f, u_c)
    t = n * rig.ts_s - rig.delay_s
    f, co = rig.fine, rig.coarse
    assert lr.truth.x_f == pytest.approx(f.K_af_N_per_V * u_f * t**2 / (2 * f.m_f_kg), rel=1e-9)
    assert lr.truth.x_c == pytest.approx((co.K_ac_N_per_V * u_c - f.K_af_N_per_V * u_f) * t**2
                                         / (2 * co.m_c_kg), rel=1e-9)


def test_a_random_input_matches_scipys_continuous_simulation_with_the_delay():
    """u[n] applied over [n Ts + d, (n+1) Ts + d): the continuous input on a grid of Ts/2 = d."""
    A, B = _continuous(RIG)
    ts, n = RIG.ts_s, 400
    rnd = np.random.default_rng(1)
    u = np.column_stack((rnd.uniform(-0.2, 0.2, n), rnd.uniform(-0.05, 0.05, n)))  # V
    lr = LinearRig(RIG, noise=False)
    states = [np.array([lr.truth.x_f, lr.truth.v_f, lr.truth.x_c, lr.truth.v_c])]
    for u_f, u_c in u:
        lr.step(u_f, u_c)
        t = lr.truth
        states.append(np.array([t.x_f, t.v_f, t.x_c, t.v_c]))
    force = np.column_stack((u[:, 0], RIG.coarse.K_ac_N_per_V * u[:, 1]))
    grid = np.zeros((2 * n + 1, 2))  # half ticks: [n Ts, n Ts + d) holds u[n-1], [n Ts + d, ...) u[n]
    grid[1::2] = force
    grid[2::2] = force
    sys_c = signal.StateSpace(A, B, np.eye(4), np.zeros((4, 2)))
    _, _, x = signal.lsim(sys_c, grid, np.arange(2 * n + 1) * ts / 2, interp=False)
    ref = x[::2]
    got = np.array(states)
    scale = np.abs(ref).max(axis=0)
    assert np.all(scale > 0) and np.all(np.abs(got - ref).max(axis=0) < 1e-9 * scale)
    undelayed = LinearRig(NO_DELAY, noise=False)
    for u_f, u_c in u[:50]:
        undelayed.step(u_f, u_c)
    assert abs(undelayed.truth.v_f - ref[50, 1]) > 1e-3 * scale[1]  # the delay is what makes them agree


def test_the_kernel_on_the_rigs_arrays_is_step_bit_for_bit():
    a, b = LinearRig(RIG, seed=9), LinearRig(RIG, seed=9)
    m, p, x, rng = b.kernel_arrays()
    for n in range(300):
        u = (0.3 * np.sin(n / 5), 0.1 * np.cos(n / 9))
        ma = a.step(*u)
        linear_step(m, p, x, rng, *u)
        mb = b.measurement()
        assert (ma.tick, ma.x_f, ma.x_c, ma.lock_f, ma.lock_c) == (mb.tick, mb.x_f, mb.x_c, mb.lock_f,
                                                                   mb.lock_c)
    assert np.array_equal(a.kernel_arrays()[2], x) and np.array_equal(a.kernel_arrays()[3], rng)
    assert x[LinearState.TICK] == 300


def test_the_noise_stream_is_standard_normal_and_restarts_with_reset():
    s, x = rng_state(3), np.zeros(len(LinearState))
    z = np.array([standard_normal(x, s) for _ in range(20000)])
    assert abs(z.mean()) < 4 / np.sqrt(z.size) and abs(z.std() - 1) < 0.02
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert not np.array_equal(rng_state(3), rng_state(4))
    lr = LinearRig(RIG.updated({"sensor": {"noise_std_m": 5e-9}}), seed=5)
    first = [lr.step(0.0, 0.0).x_f for _ in range(20)]
    lr.reset()
    assert [lr.step(0.0, 0.0).x_f for _ in range(20)] == first
    assert len(set(first)) > 3  # the noise shows in the counts
