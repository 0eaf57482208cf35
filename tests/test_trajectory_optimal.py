"""ruckig's time-optimal jerk-limited moves: closed forms, ruckig's own evaluation, limits, move files."""

import math
import re

import numpy as np
import pytest
import ruckig
from scipy.integrate import cumulative_trapezoid

from dsa_mj.params import ConfigError, RigParams
from dsa_mj.trajectory.optimal import (
    JerkLimitedTrajectory,
    JerkLimits,
    check_move_fits_rig,
    load_move,
    ruckig_version,
    save_move,
    time_optimal,
)

FS = 20e3
T0 = 0.013  # an arbitrary start time, s
L = 0.1


def limits(v=0.38, a=24.0, j=2000.0, brake=None) -> JerkLimits:
    return JerkLimits(v_max_m_per_s=v, a_max_m_per_s2=a, j_max_m_per_s3=j, a_brake_max_m_per_s2=brake)


CASES = {
    "forward": time_optimal(0.0, L, limits(), t0_s=T0),
    "back 100 -> 0 mm": time_optimal(L, 0.0, limits(), t0_s=T0),
    "asymmetric, back": time_optimal(0.08, 0.01, limits(0.3, 15.0, 900.0, brake=27.0), t0_s=T0),
    "short, no cruise": time_optimal(0.02, 0.0205, limits(0.38, 24.0, 500.0), t0_s=T0),
}


def ticks(tr, margin_s=0.02):
    n0, n1 = math.floor((tr.t0_s - margin_s) * FS), math.ceil((tr.t_end_s + margin_s) * FS)
    return np.arange(n0, n1) / FS


def closed_form_duration(dist, v, a, a_brake, j):
    """A move that reaches v, a and a_brake (v >= a^2/j and a_brake^2/j): speed-up t_u = v/a + a/j
    covering v t_u / 2 (the profile is point-symmetric about its middle), braking likewise,
    cruise at v for the rest: T = dist/v + (t_u + t_b)/2."""
    assert v >= a * a / j and v >= a_brake * a_brake / j
    t_u, t_b = v / a + a / j, v / a_brake + a_brake / j
    return dist / v + 0.5 * (t_u + t_b)


@pytest.mark.parametrize(
    ("v", "a", "brake", "j"),
    [
        (0.38, 24.0, 24.0, 2000.0),
        (0.38, 24.0, 24.0, 20000.0),
        (0.3, 12.0, 20.0, 5000.0),
        (0.2, 5.0, 9.0, 800.0),
    ],
)
def test_duration_matches_the_closed_form_when_every_limit_is_reached(v, a, brake, j):
    tr = time_optimal(0.0, L, limits(v, a, j, brake=brake))
    assert tr.duration_s == pytest.approx(closed_form_duration(L, v, a, brake, j), abs=1e-12)
    back = time_optimal(L, 0.0, limits(v, a, j, brake=brake))
    assert back.duration_s == pytest.approx(tr.duration_s, abs=1e-12)
    assert tr.v_max_m_per_s == pytest.approx(v, rel=1e-12)
    assert tr.j_max_m_per_s3 == pytest.approx(j, rel=1e-12)


def test_durations_of_design_section_9():
    # docs/design.md §9: 100 mm at 0.38 m/s, 24 m/s^2 (ruckig 0.19 facts, to the millisecond)
    got = [time_optimal(0.0, L, limits(j=j)).duration_s for j in (500.0, 2000.0, 5000.0, 20000.0)]
    assert [round(1e3 * t) for t in got] == [318, 291, 284, 280]


@pytest.mark.parametrize("tr", CASES.values(), ids=CASES.keys())
def test_endpoints_and_rest(tr):
    t = np.array([tr.t0_s - 1.0, tr.t0_s, tr.t_end_s, tr.t_end_s + 1.0])
    r, r_d, r_dd = tr.evaluate(t)
    assert r[0] == r[1] == tr.start_m
    assert r[2] == r[3] == tr.end_m  # exactly, from the arrival on
    assert np.array_equal(r_d, np.zeros(4)) and np.array_equal(r_dd, np.zeros(4))
    # just before arrival: within rounding of the target, nearly at rest
    r, r_d, _ = tr.evaluate(tr.t_end_s - 1e-9)
    assert abs(r - tr.end_m) < 1e-15 and abs(r_d) < 1e-9 * tr.a_max_m_per_s2 + 1e-15


@pytest.mark.parametrize("tr", CASES.values(), ids=CASES.keys())
def test_limits_respected(tr):
    t = ticks(tr)
    r, r_d, r_dd = tr.evaluate(t)
    lim = tr.limits
    tol = 1e-12
    assert np.abs(r_d).max() <= lim.v_max_m_per_s * (1 + tol)
    speeding_up = r_d * r_dd > 0  # |r'| grows: the speed-up limit; else the braking limit
    assert np.abs(r_dd[speeding_up]).max(initial=0.0) <= lim.a_max_m_per_s2 * (1 + tol)
    assert np.abs(r_dd[~speeding_up]).max(initial=0.0) <= lim.a_brake_max_m_per_s2 * (1 + tol)
    jerk = np.diff(r_dd) * FS  # r'' is continuous and piecewise linear: its slope is the jerk
    assert np.abs(jerk).max() <= lim.j_max_m_per_s3 * (1 + 1e-9)
    assert lo_hi(r) == lo_hi(np.array([tr.start_m, tr.end_m]))  # no overshoot
    assert tr.v_max_m_per_s <= lim.v_max_m_per_s * (1 + tol)
    # the peak may fall between ticks: r'' moves at most j_max / FS from one tick to the next
    assert 0 <= tr.a_max_m_per_s2 - np.abs(r_dd).max() <= lim.j_max_m_per_s3 / FS


def lo_hi(x):
    return float(x.min()), float(x.max())


@pytest.mark.parametrize("tr", CASES.values(), ids=CASES.keys())
def test_derivatives_integrate_back(tr):
    t = np.linspace(tr.t0_s - 0.01, tr.t_end_s + 0.01, 200001)
    r, r_d, r_dd = tr.evaluate(t)
    dt = t[1] - t[0]
    v_int = r_d[0] + cumulative_trapezoid(r_dd, t, initial=0.0)
    x_int = r[0] + cumulative_trapezoid(r_d, t, initial=0.0)
    # trapezoid rule on a piecewise-linear r'': exact but for the kinks (|jump in jerk| dt^2 / 8 each)
    assert np.abs(v_int - r_d).max() <= 8 * tr.limits.j_max_m_per_s3 * dt**2 + 1e-14
    assert np.abs(x_int - r).max() <= 1e-9 * abs(tr.distance_m)


@pytest.mark.parametrize("tr", CASES.values(), ids=CASES.keys())
def test_agrees_with_ruckig_at_time_and_at(tr):
    otg, inp, ref = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [tr.start_m], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [tr.end_m], [0.0], [0.0]
    lim = tr.limits
    forward = tr.distance_m > 0
    inp.max_velocity, inp.max_jerk = [lim.v_max_m_per_s], [lim.j_max_m_per_s3]
    inp.max_acceleration = [lim.a_max_m_per_s2 if forward else lim.a_brake_max_m_per_s2]
    inp.min_acceleration = [-(lim.a_brake_max_m_per_s2 if forward else lim.a_max_m_per_s2)]
    otg.calculate(inp, ref)
    assert ref.duration == pytest.approx(tr.duration_s, abs=1e-15)
    t = ticks(tr, 0.0)[1:-1]
    want = np.array([[x[0] for x in ref.at_time(tk - tr.t0_s)] for tk in t])
    got = np.stack(tr.evaluate(t), axis=1)
    assert np.abs(got - want).max(axis=0).tolist() <= [1e-15, 1e-15, 1e-12]
    # the per-tick path is the same arithmetic: bit for bit
    idx = np.arange(0, t.size, 37)
    assert [tr.at(t[i]) for i in idx] == [tuple(got[i]) for i in idx]


def test_evaluating_a_run_is_fast():
    import time

    tr = CASES["forward"]
    t = np.arange(round(2.5 * FS)) / FS  # a 2.5 s record at 20 kHz
    tr.evaluate(t)
    t0 = time.perf_counter()
    tr.evaluate(t)
    assert time.perf_counter() - t0 < 0.25  # ~15 ms here; ruckig's at_time per sample ~25 ms


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="j_max_m_per_s3"):
        limits(j=0.0)
    with pytest.raises(ValueError, match="v_max_m_per_s"):
        limits(v=math.nan)
    with pytest.raises(ValueError, match="start != target"):
        time_optimal(0.05, 0.05, limits())
    with pytest.raises(ValueError, match="target_m"):
        time_optimal(0.0, math.inf, limits())
    with pytest.raises(ValueError, match="JerkLimits"):
        JerkLimitedTrajectory(distance_m=0.1, limits={"v": 1})


def test_move_file_round_trip_bit_for_bit(tmp_path):
    tr = time_optimal(0.1, 0.0, limits(0.3791234567891234, 19.87654321, 1234.5678, brake=23.4567), t0_s=0.5)
    path = save_move(tmp_path / "move.toml", tr, extra={"found": {"by": "test"}}, comment="a test\nmove")
    text = path.read_text()
    assert text.startswith("# a test\n# move\n") and f'version = "{ruckig_version()}"' in text
    back = load_move(path, t0_s=0.5)
    assert back == tr
    t = ticks(tr)
    for a, b in zip(tr.evaluate(t), back.evaluate(t), strict=True):
        assert np.array_equal(a, b)


def test_move_file_problems_are_named(tmp_path):
    tr = CASES["forward"]
    path = save_move(tmp_path / "move.toml", tr)
    text = path.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("dsa-mj move 1", "something else"))
    with pytest.raises(ValueError, match="not a move file"):
        load_move(bad)
    bad.write_text(text.replace("j_max_m_per_s3", "jerk"))
    with pytest.raises(ValueError, match="missing key 'j_max_m_per_s3'"):
        load_move(bad)
    bad.write_text(text.replace(f"duration_s = {tr.duration_s!r}", "duration_s = 0.3"))
    with pytest.raises(ValueError, match="computes a"):
        load_move(bad)
    bad.write_text("not = [toml")
    with pytest.raises(ValueError, match="not a TOML move file"):
        load_move(bad)
    bad.write_text(text.replace("[move]\n", "move = 5\n[unused]\n"))  # a table that is not a table
    with pytest.raises(ConfigError, match=f"^{re.escape(str(bad))}: .*wrong type"):
        load_move(bad)
    bad.write_text(text.replace(f"duration_s = {tr.duration_s!r}", 'duration_s = "long"'))
    with pytest.raises(ConfigError, match=f"^{re.escape(str(bad))}: .*'long'"):
        load_move(bad)
    bad.write_text(text.replace(f"duration_s = {tr.duration_s!r}", "duration_s = [1.0]"))
    with pytest.raises(ConfigError, match=f"^{re.escape(str(bad))}: "):
        load_move(bad)


RIG = RigParams.default()


def test_peak_accelerations_split_speeding_up_and_braking():
    for tr in CASES.values():  # against the sampled r'' (sign of r' r''), and the overall peak
        _, v, a = tr.evaluate(ticks(tr))
        up, brake = tr.peak_accelerations_m_per_s2
        assert max(up, brake) == tr.a_max_m_per_s2
        step = tr.limits.j_max_m_per_s3 / FS  # how far r'' moves between two samples
        for exact, sampled in ((up, np.abs(a[v * a > 0]).max()), (brake, np.abs(a[v * a < 0]).max())):
            assert sampled <= exact * (1 + 1e-12) and exact - sampled <= step


def test_a_move_beyond_the_rigs_limits_is_refused_naming_the_key():
    cap = (RIG.coarse.F_max_N - RIG.friction.max_N) / RIG.coarse.m_c_kg  # |r''| the motor can give
    v_lock = RIG.sensor.v_max_m_per_s
    lo, hi = RIG.friction.rail_min_m, RIG.friction.rail_max_m
    ok = limits(0.95 * v_lock, 0.95 * cap, 2000.0)
    check_move_fits_rig(time_optimal(lo, hi, ok), RIG)  # the whole rail, just inside every limit
    # limits a move never reaches demand nothing: README's best move (a 28.9 > cap, peaks at 12 m/s^2)
    check_move_fits_rig(time_optimal(0.0, L, limits(0.3793, 28.94, 384.0, brake=16.05)), RIG)
    refused = {
        "limits.v_max_m_per_s": time_optimal(0.0, L, limits(v_lock, 0.95 * cap, 2000.0)),
        "limits.a_max_m_per_s2": time_optimal(0.0, L, limits(0.3, 1.05 * cap, 1e5, brake=0.5 * cap)),
        "limits.a_brake_max_m_per_s2": time_optimal(L, 0.0, limits(0.3, 0.5 * cap, 1e5, brake=1.05 * cap)),
        "move.start_m": time_optimal(lo - 1e-3, L, ok),
        "move.target_m": time_optimal(0.0, hi + 1e-3, ok),
    }
    ranges = {"limits.v_max_m_per_s": f"< sensor.v_max_m_per_s = {v_lock:g}",
              "limits.a_max_m_per_s2": f"<= coarse.F_max_N = {RIG.coarse.F_max_N:g}",
              "limits.a_brake_max_m_per_s2": f"<= coarse.F_max_N = {RIG.coarse.F_max_N:g}",
              "move.start_m": f"rail_max_m = {lo:g} .. {hi:g} m",
              "move.target_m": f"rail_max_m = {lo:g} .. {hi:g} m"}
    for key, tr in refused.items():
        with pytest.raises(ConfigError) as e:
            check_move_fits_rig(tr, RIG)
        msg = str(e.value)
        assert msg.startswith(f"{key} = ") and ranges[key] in msg and "\n" not in msg, msg


def test_readme_move_example_runs(tmp_path, monkeypatch, capsys):
    from pathlib import Path

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    (block,) = [b for b in readme.split("```py\n")[1:] if "time_optimal" in b]
    monkeypatch.chdir(tmp_path)
    exec(compile(block.split("```")[0], "README.md", "exec"), {})
    # 100 mm at 0.38 m/s with both accelerations and the jerk reached: closed form of the duration
    want_ms = 1e3 * closed_form_duration(L, 0.38, 20.0, 24.0, 2000.0)
    assert capsys.readouterr().out.strip() == f"{want_ms:.1f} ms, peak 0.38 m/s, 24.0 m/s^2"
    assert (tmp_path / "move.toml").is_file()
