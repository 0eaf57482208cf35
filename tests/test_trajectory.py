"""Trajectories of Sec. 4.6 against closed forms, numerical derivatives and each other."""

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import (
    LinearAccelerationTrajectory,
    MinimumJerkTrajectory,
    Trajectory,
    linear_acceleration,
    minimum_jerk,
    paper_trajectory,
    tr1,
    tr2,
    tr3,
)

T0 = 0.013  # an arbitrary start time, s, so that nothing relies on t0 = 0

CASES = [
    tr1(T0),
    tr2(T0),
    tr3(T0),
    # triangular (no cruise), moving back
    linear_acceleration(distance_m=-0.04, t_acc_s=0.03, t_const_s=0.0, t0_s=T0, start_m=0.1),
    minimum_jerk(distance_m=-0.1, duration_s=0.55, t0_s=T0, start_m=0.1),  # 100 mm -> 0
]


def grid(tr: Trajectory, n: int = 40001) -> np.ndarray:
    return np.linspace(tr.t0_s - 0.05 * tr.duration_s, tr.t_end_s + 0.05 * tr.duration_s, n)


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_endpoints_rest_before_and_after(tr):
    t = np.array([tr.t0_s - 1.0, tr.t0_s, tr.t_end_s, tr.t_end_s + 1.0])
    r, r_d, r_dd = tr.evaluate(t)
    assert r[0] == tr.start_m and r[1] == tr.start_m
    assert r[2] == pytest.approx(tr.end_m, abs=1e-15) and r[3] == tr.end_m
    assert np.array_equal(r_d, np.zeros(4))
    assert r_dd[0] == 0.0 and r_dd[3] == 0.0 and r_dd[2] == 0.0


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_derivatives_integrate_back(tr):
    # Independent of the closed forms' derivation: integrating r_dd gives r_d, integrating r_d gives r.
    t = grid(tr)
    r, r_d, r_dd = tr.evaluate(t)
    v_int = r_d[0] + cumulative_trapezoid(r_dd, t, initial=0.0)
    x_int = r[0] + cumulative_trapezoid(r_d, t, initial=0.0)
    dt = t[1] - t[0]
    # the trapezoid rule errs by at most |jump| dt / 2 at each jump of Tr1's r_dd: 4 a_max in all
    assert np.max(np.abs(v_int - r_d)) <= 2 * tr.a_max_m_per_s2 * dt + 1e-12
    assert np.max(np.abs(x_int - r)) <= 1e-6 * abs(tr.distance_m)


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_derivatives_match_central_differences(tr):
    t = grid(tr)
    _, r_d, r_dd = tr.evaluate(t)
    h = 1e-6 * tr.duration_s
    rp, r_dp, _ = tr.evaluate(t + h)
    rm, r_dm, _ = tr.evaluate(t - h)
    v_num = (rp - rm) / (2 * h)
    a_num = (r_dp - r_dm) / (2 * h)
    # away from Tr1's acceleration jumps, where the central difference of r_d is not r_dd
    if isinstance(tr, LinearAccelerationTrajectory):
        jumps = np.array([tr.t0_s, tr.t0_s + tr.t_acc_s, tr.t_end_s - tr.t_acc_s, tr.t_end_s])
        smooth = np.min(np.abs(t[:, None] - jumps[None, :]), axis=1) > 2 * h
    else:
        smooth = np.ones_like(t, dtype=bool)
    assert np.max(np.abs(v_num - r_d)) <= 1e-6 * tr.v_max_m_per_s
    assert np.max(np.abs(a_num - r_dd)[smooth]) <= 1e-5 * tr.a_max_m_per_s2


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_continuity(tr):
    # r and r_d are continuous everywhere (tiny step across every breakpoint); r_dd too for min jerk
    breaks = [tr.t0_s, tr.t_end_s]
    if isinstance(tr, LinearAccelerationTrajectory):
        breaks += [tr.t0_s + tr.t_acc_s, tr.t_end_s - tr.t_acc_s]
    eps = 1e-6 * tr.duration_s  # wider than BREAKPOINT_SNAP_S, so both sides are really evaluated
    for tb in breaks:
        r, r_d, r_dd = tr.evaluate(np.array([tb - eps, tb + eps]))
        lo, hi = (r[0], r_d[0], r_dd[0]), (r[1], r_d[1], r_dd[1])
        assert abs(hi[0] - lo[0]) <= 2 * tr.v_max_m_per_s * eps + 1e-15
        assert abs(hi[1] - lo[1]) <= 2 * tr.a_max_m_per_s2 * eps + 1e-15
        if isinstance(tr, MinimumJerkTrajectory):
            j_max = 60 * abs(tr.distance_m) / tr.duration_s**3  # peak jerk of (27), at the ends
            assert abs(hi[2] - lo[2]) <= 2 * j_max * eps * (1 + 1e-9)


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_peak_properties_match_samples(tr):
    t = grid(tr, 200001)
    _, r_d, r_dd = tr.evaluate(t)
    assert np.max(np.abs(r_d)) == pytest.approx(tr.v_max_m_per_s, rel=1e-6)
    assert np.max(np.abs(r_dd)) == pytest.approx(tr.a_max_m_per_s2, rel=1e-6)
    # monotone: the reference never overshoots the target
    dr = np.diff(tr.evaluate(t)[0]) * np.sign(tr.distance_m)
    assert dr.min() >= -1e-15  # float rounding of r near its end, m


def test_minimum_jerk_closed_forms():
    L, T = 0.1, 0.55
    tr = minimum_jerk(L, T)
    assert tr.v_max_m_per_s == pytest.approx(1.875 * L / T, rel=1e-12)
    assert tr.a_max_m_per_s2 == pytest.approx(5.7735 * L / T**2, rel=1e-5)
    r, r_d, r_dd = tr.evaluate(T / 2)
    assert (r, r_d, r_dd) == pytest.approx((L / 2, 1.875 * L / T, 0.0), abs=1e-15)
    s = 0.5 - math.sqrt(3) / 6  # where the acceleration peaks
    assert tr.evaluate(s * T)[2] == pytest.approx(5.7735 * L / T**2, rel=1e-5)
    # (27) at an arbitrary point, written out independently
    tq = 0.3 * T
    assert tr.evaluate(tq)[0] == pytest.approx(L * (6 * 0.3**5 - 15 * 0.3**4 + 10 * 0.3**3), rel=1e-14)


def test_paper_trajectories():
    one, two, three = tr1(), tr2(), tr3()
    assert one.v_max_m_per_s == pytest.approx(1 / 3, rel=1e-12)  # 0.333 m/s
    assert one.a_max_m_per_s2 == pytest.approx(10 / 3, rel=1e-12)
    assert one.duration_s == pytest.approx(0.4) and one.t_const_s == pytest.approx(0.2)
    assert two.duration_s == 0.55 and three.duration_s == 5.0
    assert two.v_max_m_per_s == pytest.approx(0.341, abs=5e-4)  # "0.34 m/s", 85 % of 0.40 m/s
    for tr in (one, two, three):
        assert tr.distance_m == 0.1 and tr.end_m == pytest.approx(0.1)
        assert tr.v_max_m_per_s < RigParams.default().sensor.v_max_m_per_s  # never loses lock
    # the cruise of Tr1 spans [100 ms, 300 ms), also at literal times that float rounding puts on
    # the wrong side of 0.1 + 0.2
    _, r_d, r_dd = one.evaluate(np.array([0.05, 0.1, 0.2, 0.3, 0.35, 0.4]))
    assert r_dd == pytest.approx([10 / 3, 0.0, 0.0, -10 / 3, -10 / 3, 0.0], rel=1e-12, abs=0.0)
    assert r_d[1:4] == pytest.approx(1 / 3, rel=1e-12)


@pytest.mark.parametrize("t0", [0.0, 0.013, 1.1])  # start times where n*Ts rounds onto both sides
def test_tr1_on_the_tick_grid_takes_right_hand_values(t0):
    # a command held over [n Ts, (n+1) Ts) must carry the acceleration of that interval
    ts = RigParams.default().ts_s
    one = tr1(t0)
    n = np.arange(round((one.t_end_s + 0.01) / ts))
    _, _, r_dd = one.evaluate(n * ts)
    a = one.a_max_m_per_s2
    n0, n1, n2, n3 = (round(x / ts) for x in (t0, t0 + 0.1, t0 + 0.3, t0 + 0.4))
    expected = np.zeros(n.size)
    expected[n0:n1] = a
    expected[n2:n3] = -a
    assert r_dd == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert paper_trajectory("Tr2", 1.0) == tr2(1.0)


@pytest.mark.parametrize("tr", CASES, ids=lambda tr: tr.name or type(tr).__name__)
def test_scalar_vector_and_fast_path_agree_exactly(tr):
    t = grid(tr, 2001)
    r, r_d, r_dd = tr.evaluate(t)
    fast = np.array([tr.at(x) for x in t])
    scalar = np.array([[float(v) for v in tr.evaluate(x)] for x in t[::50]])
    assert np.array_equal(fast, np.column_stack([r, r_d, r_dd]))
    assert np.array_equal(scalar, fast[::50])
    assert all(isinstance(v, float) for v in tr.at(t[3]))
    r2, _, _ = tr.evaluate(t.reshape(-1, 1)[:2000].reshape(40, 50))  # any shape
    assert r2.shape == (40, 50) and np.array_equal(r2.ravel(), r[:2000])


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: minimum_jerk(duration_s=0.0), "duration_s"),
        (lambda: minimum_jerk(duration_s=-1.0), "duration_s"),
        (lambda: minimum_jerk(distance_m=float("nan")), "distance_m"),
        (lambda: minimum_jerk(t0_s=float("inf")), "t0_s"),
        (lambda: minimum_jerk(start_m="0"), "start_m"),
        (lambda: linear_acceleration(t_acc_s=0.0), "t_acc_s"),
        (lambda: linear_acceleration(t_const_s=-0.1), "t_const_s"),
        (lambda: LinearAccelerationTrajectory(distance_m=0.1, duration_s=0.1, t_acc_s=0.06), "exceeds"),
        (lambda: tr2().evaluate(np.array([0.0, np.nan])), "finite"),
        (lambda: tr1().at(float("inf")), "finite"),
        (lambda: paper_trajectory("tr4"), "unknown trajectory"),
    ],
)
def test_bad_input_raises_clear_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_frozen():
    with pytest.raises(AttributeError):
        tr1().distance_m = 0.2  # type: ignore[misc]
