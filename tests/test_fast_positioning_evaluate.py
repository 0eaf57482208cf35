"""fast_positioning's evaluation (Table 2's keys) against records with a known error history."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsa_mj.loop import SIGNALS, LoopResult, StopReason
from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import tr1
from experiments import fast_positioning as fp

RIG = RigParams.default()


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


def test_a_run_that_lost_lock_fails_the_speed_check(tmp_path):
    """The lock trips on the heads' instantaneous speed (dsa_mj/sim/plant.py), on a tick the record does
    not hold: with a lock limit of 0.1 m/s Tr1 stops on lock loss, so the run is "stopped" (its
    checks not evaluated, experiments/run.py); and the speed check of a run that lost lock fails
    whatever its recorded peak, saying why."""
    from dataclasses import replace

    from experiments.common import RunOptions
    from experiments.run import ExperimentStopped, run_experiment

    slow_lock = replace(RIG, sensor=replace(RIG.sensor, v_max_m_per_s=0.1))
    with pytest.raises(ExperimentStopped) as stopped:
        run_experiment("fast_positioning", RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True),
                       params=slow_lock)
    out = stopped.value.run.result
    assert out["runs"]["tr1"] == StopReason.LOCK_LOSS.value
    assert out["stopped"]["tr1"].startswith("control interferometer lost lock at tick")
    assert all(c["pass"] is None for c in out["checks"])
    assert not fp.speed_within_lock({"stop": StopReason.LOCK_LOSS.value, "max_speed_m_per_s": 0.09}, 0.1)
    assert fp.speed_within_lock({"stop": StopReason.COMPLETED.value, "max_speed_m_per_s": 0.09}, 0.1)
