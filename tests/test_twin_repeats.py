"""The twin check on what repeats (dsa_mj/twin/check.py): rigs with a repeatable disturbance the model
lacks, N moves on the rig against N trials of the twin, the unexplained force from the difference of
the means, its replay kept only where it brings the twin closer to the rig.

The twin here is the rig's own parameters without the disturbance (a perfect calibration of all the
rest: the test is about the disturbance; dsa-mj calibrate's whole flow is measured by
benchmarks/bench_twin_replay.py). Smoke-length records (the move from 0.05 s, 0.25 s after it).

Targets (the issue's): the twin with its replay (where kept) within 25 % of the rig's max |r - x_f| in
motion on Tr1 and Tr2, and never further from the rig than the twin without replay. The second is
asserted on twin trials neither the estimate nor the keep-or-reject judgement saw; the first is
reported (printed) with the figures, the full-length figures are in docs/measured.md.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from dsa_mj.params import DisturbanceParams, RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.trajectory.moves import tr1, tr2
from dsa_mj.twin.check import judge_replay, mean_summary, run_on_twin, summarise, twin_check

PRIOR = RigParams.default()
FS = PRIOR.fs_hz
T0_S, REST_S = 0.05, 0.25  #: smoke length: the move from T0_S, the record REST_S after its end
TRIALS = 3
RIG_SEED, TWIN_SEED = 5, 105
KEY = "max_abs_error_motion_m"


def _lens_force(kind: str, seconds: float) -> np.ndarray:
    """A repeatable lens force from each move's start, while the carriage moves (0.05-0.6 s), N."""
    n = round(seconds * FS)
    t = np.arange(n) / FS
    moving = (t > T0_S) & (t < 0.6)
    if kind == "ripple":  # a 50 Hz ripple and a 150 Hz tone
        F = 1e-3 * np.sin(2 * np.pi * 50 * t) + 0.5e-3 * np.sin(2 * np.pi * 150 * t)
    else:  # "noise": band-limited (20-500 Hz), the same every move
        F = signal.lfilter(*signal.butter(2, [20.0, 500.0], btype="band", fs=FS),
                           np.random.default_rng(5).standard_normal(n))
        F = F * 0.5e-3 / np.std(F)
    return F * moving


#: the disturbed rigs: (name, cogging N, lens force kind or None)
RIGS = (("cogging 5 N + ripple", 5.0, "ripple"), ("cogging 8 N", 8.0, None), ("lens noise", 0.0, "noise"))


def _rig(tmp_path, cogging_N: float, force: str | None) -> RigParams:
    params = PRIOR.updated({"coarse": {"cogging_N": cogging_N}})
    if force is None:
        return params
    path = save_lens_force(tmp_path / "lens_force.npz", _lens_force(force, 2.0), FS, force)
    return replace(params, disturbance=DisturbanceParams(file=str(path)))


@pytest.mark.parametrize("name, cogging_N, force", RIGS, ids=[r[0] for r in RIGS])
def test_a_kept_replay_brings_the_twin_closer_and_a_rejected_one_is_not_written(tmp_path, name, cogging_N,
                                                                                 force):
    rig = _rig(tmp_path, cogging_N, force)
    for traj in (tr1(T0_S), tr2(T0_S)):
        duration = traj.t_end_s + REST_S
        out = tmp_path / traj.name
        chk = twin_check(lambda j, rig=rig: Plant(rig, seed=RIG_SEED, trial=j + 1), PRIOR, traj, duration,
                         out, seed=TWIN_SEED, trials=TRIALS)
        r, t, p = (getattr(s, KEY) for s in (chk.rig, chk.twin, chk.replay))
        assert chk.trials == TRIALS and chk.unexplained.trials_rig == chk.unexplained.trials_twin == TRIALS
        assert chk.replay_kept == (abs(p - r) < abs(t - r))
        assert chk.replay_verdict.startswith("replay kept: " if chk.replay_kept else "replay rejected: ")
        assert f"vs rig {r * 1e9:.1f} nm (without replay {t * 1e9:.1f} nm)" in chk.replay_verdict
        file = out / f"unexplained_{chk.name}.npz"
        assert file.exists() == chk.replay_kept
        assert chk.file == (file if chk.replay_kept else None)
        # held out: twin trials the estimate and the judgement did not see, with the file where kept
        held = range(2 * TRIALS, 3 * TRIALS)
        replayed = replace(PRIOR, disturbance=DisturbanceParams(file=str(file)))
        twin_params = replayed if chk.replay_kept else PRIOR
        without = mean_summary([summarise(x["e"], x["rel"], traj, FS) for x in
                                (run_on_twin(PRIOR, traj, duration, TWIN_SEED, trial=j) for j in held)])
        used = mean_summary([summarise(x["e"], x["rel"], traj, FS) for x in
                             (run_on_twin(twin_params, traj, duration, TWIN_SEED, trial=j,
                                          design_params=PRIOR) for j in held)])
        hw, hu = getattr(without, KEY), getattr(used, KEY)
        print(f"{name} {traj.name}: {chk.replay_verdict}; held-out trials: twin as used {hu * 1e9:.1f} nm, "
              f"without replay {hw * 1e9:.1f} nm: {100 * (hu / r - 1):+.1f} % of the rig's "
              f"(target within 25 %), without {100 * (hw / r - 1):+.1f} %")
        assert abs(hu - r) <= abs(hw - r), (name, traj.name, hu, hw, r)


def test_the_judgement_says_kept_or_rejected_with_the_figures():
    def s(e_nm: float):
        return mean_summary([summarise(np.full(100, e_nm * 1e-9), np.zeros(100), tr1(0.0), 1e3)])

    # tr1(0.0) ends at 0.4 s; 100 ticks at 1 kHz are all in motion
    kept, why = judge_replay(s(100.0), s(30.0), s(95.0))
    assert kept and why == ("replay kept: twin 95.0 nm vs rig 100.0 nm (without replay 30.0 nm), "
                            "max |r - x_f| in motion")
    kept, why = judge_replay(s(100.0), s(90.0), s(120.0))
    assert not kept
    assert why.startswith("replay rejected: twin 120.0 nm vs rig 100.0 nm (without replay 90.0 nm)")


def test_a_check_needs_two_trials_and_a_rig_per_move():
    traj = tr1(T0_S)
    with pytest.raises(ValueError, match=r"trials must be an integer >= 2 \(a spread needs two\), got 1"):
        twin_check(lambda j: Plant(PRIOR, trial=j), PRIOR, traj, 1.0, trials=1)
    with pytest.raises(TypeError, match="rig must be a callable trial -> rig"):
        twin_check(Plant(PRIOR), PRIOR, traj, 1.0)
