"""The dynamic experiments (Figs. 13-16, Table 2) in smoke mode, their evaluation, and the report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dsa_mj.loop import SIGNALS, LoopResult, StopReason
from dsa_mj.params import RigParams
from dsa_mj.trajectory import tr1
from experiments import fast_positioning as fp
from experiments import reproduce as rp
from experiments.common import RunOptions, run_experiment

RIG = RigParams.default()
CHECK_KEYS = {"name", "paper", "sim", "unit", "tolerance", "pass"}
TABLE2_KEYS = ("settling_30nm_s", "settling_10nm_s", "positioning_30nm_s", "positioning_10nm_s",
               "static_pp_m", "max_abs_error_motion_m", "max_abs_rel_m", "kf_error_static_m",
               "kf_error_motion_m", "max_speed_m_per_s", "max_force_N")


def _run(name: str, tmp_path) -> dict:
    out = run_experiment(name, RunOptions(seed=0, smoke=True, out=tmp_path, rerun="off", quiet=True))
    on_disk = json.loads((tmp_path / name / "result.json").read_text())
    assert on_disk == out
    for key in ("experiment", "seed", "smoke", "versions", "sim", "checks"):
        assert key in out
    assert out["experiment"] == name and out["smoke"] is True and out["seed"] == 0
    for c in out["checks"]:
        assert CHECK_KEYS <= set(c) and isinstance(c["pass"], bool)
    assert list((tmp_path / name / "figures").glob("*.png"))
    return out


def test_control_comparison_smoke(tmp_path):
    out = _run("control_comparison", tmp_path)
    sim = out["sim"]
    stroke = RIG.fine.stroke_m
    for name in ("smc", "leadlag"):
        s = sim[name]
        assert s["stop"] == StopReason.COMPLETED.value
        # the first 0.2 s of a slow move: nanometre errors, the carriage follows within the stroke
        assert 0 < s["max_abs_error_m"] < 1e-6
        assert 0 < s["max_abs_rel_m"] < stroke
    ratio = sim["smc"]["max_abs_rel_m"] / sim["leadlag"]["max_abs_rel_m"]
    assert sim["rel_reduction"] == pytest.approx(1 - ratio)


def test_fast_positioning_smoke(tmp_path):
    out = _run("fast_positioning", tmp_path)
    sim = out["sim"]
    for name, make in fp.TRAJECTORIES.items():
        s = sim[name]
        assert set(TABLE2_KEYS) <= set(s)
        assert s["stop"] == StopReason.COMPLETED.value and s["end_stop"] is False
        for key in ("settling_30nm_s", "settling_10nm_s"):
            assert s[key] is None  # the smoke record ends before arrival: nan in JSON
        traj = make(t0_s=sim["t0_s"])
        # the record (0.3 s, move from 0.05 s) covers Tr1's acceleration and most of Tr2's
        assert 0.5 * traj.v_max_m_per_s < s["max_speed_m_per_s"] < RIG.sensor.v_max_m_per_s
        assert 0 < s["max_force_N"] <= RIG.coarse.F_max_N
        assert 0 < s["max_abs_rel_m"] < RIG.fine.stroke_m
        assert 0 < s["max_abs_error_motion_m"] < 1e-6
        assert 0 <= s["static_pp_m"] < 20e-9  # before the move: the loop at rest
        assert 0 <= s["kf_error_static_m"] < 1e-6
        assert math.isfinite(s["kf_error_motion_m"])
    names = [c["name"] for c in out["checks"]]
    assert any("Table 2" in n for n in names) and any("static precision" in n for n in names)


def _synthetic(t_end_s: float = 2.5) -> tuple[LoopResult, object]:
    """A record with a known error history around Tr1's arrival (0.9 s with t0 = 0.5 s)."""
    traj = tr1(t0_s=0.5)
    fs = RIG.fs_hz
    n = round(t_end_s * fs)
    t = np.arange(n) / fs
    ta = traj.t_end_s
    e = np.where(t < ta + 0.020, 50e-9, np.where(t < ta + 0.060, 20e-9, 1e-9))
    e[t < traj.t0_s] = 0.0
    e[-10:] = -1e-9  # static pp 2 nm
    r = traj.evaluate(t)[0]
    x_f = r - e
    x_c = x_f - 1e-4 * np.sin(2 * np.pi * t)  # |x_f - x_c| <= 0.1 mm
    xhat_c = x_c + np.where((t >= traj.t0_s) & (t <= ta), 20e-6, 0.3e-6)
    u_c = np.where(t > ta, 0.1, 2.0)
    sig = {name: np.zeros(n) for name in SIGNALS}
    sig.update(e=e, r=r, x_f=x_f, x_f_meas=x_f, x_c=x_c, xhat_c=xhat_c, rel=x_f - x_c, u_c=u_c)
    return LoopResult(StopReason.COMPLETED, "", n, fs, sig), traj


def test_evaluate_against_a_known_record():
    res, traj = _synthetic()
    s = fp.evaluate(res, traj, K_ac_N_per_V=RIG.coarse.K_ac_N_per_V)
    ts = 1 / RIG.fs_hz
    assert s["settling_30nm_s"] == pytest.approx(0.020, abs=ts)
    assert s["settling_10nm_s"] == pytest.approx(0.060, abs=ts)
    assert s["positioning_10nm_s"] == pytest.approx(0.4 + 0.060, abs=ts)
    assert s["static_pp_m"] == pytest.approx(2e-9)
    assert s["max_abs_error_motion_m"] == pytest.approx(50e-9)
    assert s["max_abs_rel_m"] == pytest.approx(1e-4, rel=1e-6)
    assert s["kf_error_static_m"] == pytest.approx(0.3e-6)
    assert s["kf_error_motion_m"] == pytest.approx(20e-6)
    assert s["max_speed_m_per_s"] == pytest.approx(traj.v_max_m_per_s, rel=0.01)
    assert s["max_force_N"] == pytest.approx(2.0 * RIG.coarse.K_ac_N_per_V)
    assert s["u_c_pp_rest_V"] == 0.0
    assert s["rest_window_s"][0] == pytest.approx(2.5 - fp.REST_S, abs=ts)


def test_evaluate_record_ending_before_arrival_gives_nan_settling():
    res, traj = _synthetic(t_end_s=0.8)
    s = fp.evaluate(res, traj, K_ac_N_per_V=RIG.coarse.K_ac_N_per_V)
    assert math.isnan(s["settling_30nm_s"]) and math.isnan(s["positioning_10nm_s"])
    assert s["static_pp_m"] == 0.0  # the rest window falls back to before the move


def test_spread_and_report_rows_mark_missing_and_failing():
    assert rp.spread([2.0]) == "2"
    assert rp.spread([1.0, 3.0, 2.0]) == "2 (1..3)"
    assert rp.spread([1.0, math.nan]) == "1 (1..1, 1 nan)"
    check = {"name": "Tr1 error in motion", "paper": 5e-7, "sim": 1e-8, "unit": "m", "tolerance": "x",
             "pass": False}
    ok = dict(check, name="Tr1 max speed of x_f", sim=0.33, **{"pass": True})
    results = {"fast_positioning": [{"checks": [check, ok], "sim": {}}] * 2}
    rows = {r["quantity"]: r for r in rp.build_rows(results, {"fine_loop": "missing: not yet"})}
    assert rows["fine loop crossover, phase margin"]["status"] == "missing: not yet"
    assert rows["error in motion"]["passed"] is False
    assert "fails on 2/2 seeds" in rows["error in motion"]["status"]
    assert rows["speed limit"]["passed"] is True and "[2/2 pass]" in rows["speed limit"]["sim"]
    assert rows["FRF fit"]["passed"] is None  # no result at all for that experiment


def test_plan_runs_dynamic_experiments_per_seed_and_skips_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(rp, "available", lambda name: name != "fine_loop")
    jobs = rp.plan(RunOptions(seed=0, out=tmp_path, rerun="save"), [0, 3])
    names = [(j.name, j.seed) for j in jobs]
    assert ("fine_loop", 0) not in names
    assert names.count(("frequency_response", 0)) == 1
    assert ("fast_positioning", 3) in names and ("control_comparison", 3) in names
    extra = [j for j in jobs if j.seed == 3]
    assert all(j.rerun == "off" and j.out == tmp_path / "seeds" / "seed_3" for j in extra)
    assert all(j.rerun == "save" and j.out == tmp_path for j in jobs if j.seed == 0)


def test_observability_row_is_computed_from_the_design():
    checks = rp.observability_checks()["checks"]
    assert all(c["pass"] for c in checks)
    k, m_f = RIG.fine.k_N_per_m, RIG.fine.m_f_kg  # (10) in closed form from the rig's own values
    assert checks[0]["sim"] == pytest.approx(k**2 / m_f**2, rel=1e-9)
    rows = {r["quantity"]: r for r in rp.build_rows({"design": [{"checks": checks}]}, {})}
    assert rows["observability (10)"]["passed"] is True
