"""Calibration (dsa_mj/twin/calibrate.py), the plant's replay hook (dsa_mj/sim/replay.py) and the twin check
(dsa_mj/twin/check.py): a rig 10-20 % off the prior identified with the short plan, its calibrated TOML,
and a hidden lens force the model lacks, turned into a replay file and replayed."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.identification.fine import FinePlan
from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
from dsa_mj.identification.session import Envelope
from dsa_mj.loop import LoopLimits, run_loop
from dsa_mj.params import ConfigError, DisturbanceParams, RigParams
from dsa_mj.sim.plant import Plant, PlantOptions
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.trajectory.moves import minimum_jerk, tr2
from dsa_mj.twin.calibrate import calibrate
from dsa_mj.twin.check import twin_check, unexplained_force

PRIOR = RigParams.default()
FS = PRIOR.fs_hz
#: rig D: another combination 10-20 % off the prior
RIG_D = PRIOR.updated({
    "fine": {"k_N_per_m": 42.0 * 0.85, "c_N_s_per_m": 0.035 * 1.15, "K_af_N_per_V": 0.0259 * 1.1},
    "coarse": {"K_ac_N_per_V": 51.0 * 1.12},
    "frame": {"k_N_per_m": PRIOR.frame.k_N_per_m * 1.1, "c_N_s_per_m": PRIOR.frame.c_N_s_per_m * 1.2},
    "floor": {"rms_m": PRIOR.floor.rms_m * 1.15},
    "friction": {k: getattr(PRIOR.friction, k) * 0.9 for k in ("mean_N", "min_N", "max_N", "std_N")},
})
REQUIRED = ("fine.k_N_per_m", "fine.c_N_s_per_m", "fine.K_af_N_per_V", "coarse.K_ac_N_per_V",
            "friction.mean_N", "friction.std_N", "friction.min_N", "friction.max_N", "floor.rms_m",
            "sensor.noise_std_m", "frame.mode_hz", "frame.zeta")


@pytest.fixture(scope="module")
def cal_d():
    ident = identify_rig(Plant(RIG_D, seed=21), PRIOR, IdentificationPlan.short())
    assert ident.completed, ident.stopped
    return calibrate(ident)


# -- the replay hook -------------------------------------------------------------------------------
def _run(params: RigParams, seconds: float = 0.1, seed: int = 4):
    traj = minimum_jerk(distance_m=1e-3, duration_s=0.05, t0_s=0.01, start_m=0.03)
    return run_loop(Plant(params, seed=seed), DSAController(make_design(params=PRIOR)), traj, seconds,
                    LoopLimits.from_rig(PRIOR))


def test_a_zero_replay_is_bit_identical_to_none(tmp_path):
    path = save_lens_force(tmp_path / "zero.npz", np.zeros(1000), FS, "nothing")
    a = _run(PRIOR)
    b = _run(replace(PRIOR, disturbance=DisturbanceParams(file=str(path))))
    for name in ("x_f_meas", "x_f", "x_c", "u_f", "u_c"):
        assert np.array_equal(a[name], b[name])


def test_a_replayed_force_deflects_the_lens_by_F_over_k_and_stops_at_the_file_end(tmp_path):
    """Actuators off, no floor or noise: a 1 mN force on the lens for 0.5 s holds it at F/k (the
    suspension, (4)); after the file's last sample the force is 0 and the lens returns."""
    F, n = 1e-3, round(0.5 * FS)
    path = save_lens_force(tmp_path / "step.npz", np.full(n, F), FS, "step")
    p = Plant(replace(PRIOR, disturbance=DisturbanceParams(file=str(path))),
              options=PlantOptions(floor=False, sensor_noise=False, quantise=False))
    p.reset(0.05)
    lens = []
    for _ in range(round(1.0 * FS)):
        p.step(0.0, 0.0)
        lens.append(p.truth.x_f - p.truth.x_c)
    assert lens[n - 1] == pytest.approx(F / PRIOR.fine.k_N_per_m, rel=0.01)
    assert abs(lens[-1]) < 0.01 * F / PRIOR.fine.k_N_per_m


def test_bad_replay_files_are_refused_with_one_line(tmp_path):
    path = save_lens_force(tmp_path / "slow.npz", np.zeros(10), 1000.0, "wrong rate")
    with pytest.raises(ConfigError, match="1000 Hz"):
        Plant(replace(PRIOR, disturbance=DisturbanceParams(file=str(path))))
    with pytest.raises(ConfigError, match="not found"):
        Plant(replace(PRIOR, disturbance=DisturbanceParams(file=str(tmp_path / "none.npz"))))


def test_a_config_names_its_replay_file_relative_to_itself(tmp_path):
    save_lens_force(tmp_path / "f.npz", np.ones(5), FS, "x")
    (tmp_path / "twin.toml").write_text('[disturbance]\nfile = "f.npz"\nscale = 0.5\n')
    p = RigParams.from_toml(tmp_path / "twin.toml")
    assert p.disturbance.file == str((tmp_path / "f.npz").resolve()) and p.disturbance.scale == 0.5
    with pytest.raises(ConfigError, match="must be a string"):
        PRIOR.updated({"disturbance": {"file": 3.0}})


# -- calibration ---------------------------------------------------------------------------------
def test_calibrated_toml_reads_back_and_says_where_each_value_comes_from(cal_d, tmp_path):
    path = tmp_path / "calibrated.toml"
    path.write_text(cal_d.to_toml("calibrated in a test"))
    assert RigParams.from_toml(path) == cal_d.params
    tomllib.loads(path.read_text())  # plain TOML
    lines = [ln for ln in path.read_text().splitlines() if "=" in ln and not ln.startswith("#")]
    assert all("# identified:" in ln or "# prior:" in ln for ln in lines)
    for key in REQUIRED:
        e = cal_d.estimates[key]
        assert set(e) == {"estimate", "std", "prior", "unit"}
        assert math.isfinite(e["estimate"]) and e["std"] > 0
    assert cal_d.estimates["fine.k_N_per_m"]["prior"] == PRIOR.fine.k_N_per_m
    assert "fine.tau_coil_s" in cal_d.kept and "floor.highpass_hz" in cal_d.kept
    assert not set(cal_d.kept) & {"fine.k_N_per_m", "coarse.K_ac_N_per_V", "frame.k_N_per_m", "floor.rms_m"}


def test_calibrated_params_are_the_rig(cal_d):
    p, t = cal_d.params, RIG_D
    assert abs(p.fine.k_N_per_m / t.fine.k_N_per_m - 1) < 0.05
    assert abs(p.fine.K_af_N_per_V / t.fine.K_af_N_per_V - 1) < 0.05
    assert abs(p.fine.c_N_s_per_m / t.fine.c_N_s_per_m - 1) < 0.15
    assert abs(p.coarse.K_ac_N_per_V / t.coarse.K_ac_N_per_V - 1) < 0.05
    assert abs(p.frame.mode_hz / t.frame.mode_hz - 1) < 0.03  # the property of the moved k and m
    assert abs(p.frame.zeta / t.frame.zeta - 1) < 0.1
    assert abs(p.floor.rms_m / t.floor.rms_m - 1) < 0.25
    assert p.friction.min_N < p.friction.mean_N < p.friction.max_N


def test_a_stopped_sequence_calibrates_what_it_measured_and_says_why_the_rest_is_prior():
    plan = IdentificationPlan(fine=FinePlan(periods=2), sensitivity_periods=2,
                              steps=("fine", "sensitivity", "coarse"))
    ident = identify_rig(Plant(RIG_D, seed=3), PRIOR, plan, envelope=Envelope(max_move_s=1.0))
    assert ident.stopped is not None and ident.fine is not None and ident.coarse is None
    cal = calibrate(ident)
    assert "fine.k_N_per_m" in cal.estimates and "coarse.K_ac_N_per_V" not in cal.estimates
    assert cal.params.coarse.K_ac_N_per_V == PRIOR.coarse.K_ac_N_per_V
    assert "stopped" in cal.kept["coarse.K_ac_N_per_V"] and "longest move" in cal.kept["coarse.K_ac_N_per_V"]


# -- the unexplained part ------------------------------------------------------------------------
def test_unexplained_force_inverts_a_known_process_sensitivity():
    """e_rig = e_twin + PS * d with a known PS (a discrete resonance), two trials a side with their own
    noise: the force comes back in band."""
    n = round(1.5 * FS)
    rng = np.random.default_rng(9)
    band = signal.butter(2, [30.0, 800.0], btype="band", fs=FS)
    d = signal.filtfilt(*band, rng.standard_normal(n)) * 1e-3
    b, a = signal.iirpeak(300.0, 2.0, fs=FS)
    b = b * 1e-4  # m/N
    e_twin = rng.standard_normal((2, n)) * 1e-10
    e_rig = rng.standard_normal((2, n)) * 1e-10 + signal.lfilter(b, a, d)
    f = np.fft.rfftfreq(4096, 1 / FS)
    _, PS = signal.freqz(b, a, worN=f, fs=FS)
    un = unexplained_force(e_rig, e_twin, f, -PS, FS, band_hz=(20.0, 1500.0))  # e = r - x_f: -x_f
    inner = slice(round(0.1 * FS), n - round(0.1 * FS))
    assert np.corrcoef(un.force_N[inner], d[inner])[0, 1] > 0.98
    assert abs(np.std(un.force_N[inner]) / np.std(d[inner]) - 1) < 0.05


def _hidden_force(seconds: float) -> np.ndarray:
    """What the model lacks: band-limited noise (20-500 Hz, 0.5 mN rms) and a 150 Hz tone (0.3 mN)
    on the lens between 0.5 s and 1.0 s of every run."""
    n = round(seconds * FS)
    t = np.arange(n) / FS
    F = signal.lfilter(*signal.butter(2, [20.0, 500.0], btype="band", fs=FS),
                       np.random.default_rng(5).standard_normal(n))
    F = F * 0.5e-3 / np.std(F) + 0.3e-3 * np.sin(2 * np.pi * 150.0 * t)
    return F * ((t > 0.5) & (t < 1.0))


def test_replay_carries_a_disturbance_the_model_lacks_into_the_twin(cal_d, tmp_path):
    """The rig is rig D plus a hidden lens force (in every run, as a real rig's unexplained
    disturbance would be); the twin is calibrated on rig D (riding on the friction measured). Tr2 twice
    on both: the twin's error in motion is far below the rig's; the equivalent force, replayed by the
    twin's [disturbance], explains most of the difference (kept), and it is the hidden force within
    the band."""
    hidden = _hidden_force(1.5)
    path = save_lens_force(tmp_path / "hidden.npz", hidden, FS, "hidden")
    rig_params = replace(RIG_D, disturbance=DisturbanceParams(file=str(path)))
    twin = RigParams.from_toml(cal_d.write(tmp_path / "twin", "test"))  # the friction measured
    traj = tr2(0.45)
    chk = twin_check(lambda j: Plant(rig_params, seed=21, trial=j), twin, traj, traj.t_end_s + 0.2,
                     tmp_path / "out", seed=0, trials=2)
    assert chk.rig.max_abs_error_motion_m > 3 * chk.twin.max_abs_error_motion_m
    assert chk.replay_rms_m < 0.3 * chk.unexplained.de_rms_m
    assert abs(chk.replay.max_abs_error_motion_m / chk.rig.max_abs_error_motion_m - 1) < 0.25
    assert chk.replay_kept and chk.replay_verdict.startswith("replay kept: ")
    assert chk.file is not None and chk.file.exists()
    band = signal.butter(2, [30.0, 1000.0], btype="band", fs=FS)
    m = chk.unexplained.force_N.size
    est, true = signal.filtfilt(*band, chk.unexplained.force_N), signal.filtfilt(*band, hidden[:m])
    assert np.corrcoef(est, true)[0, 1] > 0.9


def test_the_twin_rides_on_the_friction_measured_along_the_rail(cal_d, tmp_path):
    """Calibration.write names the measured map in [friction] map_file; the twin's plant then has
    the rig's own friction profile (not a random field with its statistics) wherever it was measured."""
    toml = cal_d.write(tmp_path / "twin", "test")
    params = RigParams.from_toml(toml)
    assert params == cal_d.params and params.friction.map_file.endswith("friction_map.npz")
    x, F = cal_d.friction_map
    twin = Plant(params, seed=99).friction_map  # another seed: the map does not depend on it
    rig = Plant(RIG_D, seed=21).friction_map
    np.testing.assert_allclose([twin.breakaway_N(v) for v in x[::10]], F[::10], rtol=1e-9)
    true = np.array([rig.breakaway_N(v) for v in x])
    assert np.sqrt(np.mean((F - true) ** 2)) < 0.05 * RIG_D.friction.mean_N
    with pytest.raises(ConfigError, match="uniformly"):
        from dsa_mj.sim.friction import save_friction_map

        save_friction_map(tmp_path / "bad.npz", np.array([0.0, 1.0, 3.0]), np.ones(3))
