"""Repeated moves (``dsa-mj repeat``): the repeatable part (the mean per tick) and the random part
(the spread) of a move run N times on the same rig, against the direct loop on the plant's trials
(an independent path: the same rig's seed, trial j's noise); trials of one rig share its friction
map and differ in their floor and sensor noise."""

from __future__ import annotations

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.loop import LoopLimits, run_loop
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import tr1
from experiments import fast_positioning as fp
from experiments.learn_options import MoveOptions
from experiments.run import run_experiment

RIG = RigParams.default()


def test_a_trial_is_the_same_rig_with_new_noise():
    a, b = Plant(RIG, seed=4, trial=0), Plant(RIG, seed=4, trial=1)
    np.testing.assert_array_equal(a.friction_map.F_knots, b.friction_map.F_knots)
    ya = [a.step(0.0, 0.0).x_f for _ in range(100)]
    yb = [b.step(0.0, 0.0).x_f for _ in range(100)]
    assert ya != yb
    a.trial = 1
    a.reset()
    assert [a.step(0.0, 0.0).x_f for _ in range(100)] == yb  # trial 1 of seed 4, whichever plant
    with pytest.raises(ValueError, match="trial must be >= 0"):
        Plant(RIG, seed=4, trial=-1)


def test_repeat_splits_the_error_into_what_repeats_and_what_does_not(tmp_path):
    trials = 3
    out = run_experiment("repeat", MoveOptions(move="tr1", trials=trials, seed=6, smoke=True, out=tmp_path,
                                               rerun="off", quiet=True, figures=False))
    arrays = np.load(tmp_path / "repeat" / "repeat.npz")
    design = make_design(params=RIG)
    traj = tr1(t0_s=fp.SMOKE_T0_S)
    runs = [run_loop(Plant(RIG, seed=6, trial=j), DSAController(design), traj, fp.SMOKE_RECORD_S,
                     LoopLimits.from_rig(RIG)) for j in range(trials)]
    for name in ("e", "u_f", "u_c", "rel"):
        a = np.vstack([r[name] for r in runs])
        np.testing.assert_array_equal(arrays[f"{name}_mean"], a.mean(axis=0))
        np.testing.assert_array_equal(arrays[f"{name}_spread"], a.std(axis=0, ddof=1))
    e = out["sim"]["parts"]["e"]
    motion = (runs[0].t >= traj.t0_s) & (runs[0].t <= traj.t_end_s)
    assert e["rms_random_motion"] == pytest.approx(np.sqrt(np.mean(arrays["e_spread"][motion] ** 2)))
    # the rig's error in motion is mostly the same every move (the floor and the noise are ~1 nm)
    assert e["rms_repeatable_motion"] > 3 * e["rms_random_motion"] > 0
    assert out["sim"]["repeatable_share_motion"] > 0.9


def test_repeat_needs_two_trials(tmp_path):
    from dsa_mj.params import ConfigError

    with pytest.raises(ConfigError, match="--trials must be >= 2"):
        run_experiment("repeat", MoveOptions(move="tr1", trials=1, smoke=True, out=tmp_path, rerun="off",
                                             quiet=True, figures=False))
