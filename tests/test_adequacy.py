"""The identification checks its own adequacy (dsa_mj/measure/adequacy.py, dsa_mj/identification/adequacy.py):
each test's false-alarm rate on data its model explains, its power on data it does not, and on the
simulated rig: every check passes where the model matches, the relevant one fails where the rig has a
disturbance the model lacks (5 N of cogging, a 47 Hz lens force, a lens force that comes and goes),
and the failure reaches calibrated.toml and calibrate's summary."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from dsa_mj.cli.calibrate_report import adequacy_summary, summary
from dsa_mj.identification.adequacy import FINE_PARAMETERS, FLOOR_PARAMETERS, FRICTION_PARAMETERS
from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
from dsa_mj.measure import adequacy as A
from dsa_mj.params import DisturbanceParams, RigParams
from dsa_mj.sim.plant import Plant
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.twin.calibrate import calibrate

PRIOR = RigParams.default()
FS = PRIOR.fs_hz
#: the short plan without the steps no check reads (the sensitivity, the breakaway starts)
PLAN = replace(IdentificationPlan.short(), steps=("fine", "coarse", "rest", "floor", "friction"))
CHECKS = ("fine FRF fit (u_f -> x_f)", "coarse FRF fit, sliding (u_c -> x_c)",
          "coarse FRF fit, at rest (u_c -> x_c)", "floor: lines", "floor: stationarity",
          "friction: direction-independent force")


# -- the tests themselves, on synthetic data -----------------------------------------------------------
def _periodic_frf(rng, H0: np.ndarray, noise: np.ndarray, periods: int) -> tuple[np.ndarray, np.ndarray]:
    """H0 measured over ``periods`` periods with complex Gaussian noise (rms ``noise`` per period):
    the mean and its standard error from the spread, as dsa_mj.measure.frf.periodic_frf."""
    shape = (periods, H0.size)
    per = H0 + noise * (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2)
    H = per.mean(axis=0)
    return H, np.sqrt((np.abs(per - H) ** 2).sum(axis=0) / (periods - 1) / periods)


def test_the_frf_residual_test_holds_its_false_alarm_rate_and_sees_a_one_percent_model_error():
    rng = np.random.default_rng(7)
    f = np.geomspace(10, 500, 40)
    H0 = 1.0 / (1 - (f / 39.0) ** 2 + 0.05j * f / 39.0)
    noise = 0.003 * np.abs(H0)
    null = []
    for _ in range(60):
        H, sd = _periodic_frf(rng, H0, noise, 4)
        null.append(A.frf_residual(H, H0, sd, 4, 1e-3, seed=1))
    assert sum(s > t for s, t, _ in null) <= 1  # binomial(60, 1e-3): P(>= 2) < 2e-3
    p = np.array([p for *_, p in null])
    assert 0.35 < np.median(p) < 0.9  # uniform-ish (conservative: above 0.5 is allowed)
    H, sd = _periodic_frf(rng, H0, noise, 4)
    stat, threshold, p_bad = A.frf_residual(H, H0 * 1.01, sd, 4, 1e-3)
    assert stat > threshold and p_bad < A.FALSE_ALARM


def test_spectral_lines_see_a_sine_far_below_the_noise_rms_and_nothing_in_coloured_noise():
    rng = np.random.default_rng(3)
    b, a = signal.butter(2, [20, 60], btype="band", fs=FS)
    n, nper = 60000, 16384
    segments = (n - nper) // (nper // 2) + 1
    dof = A.welch_dof(segments)
    f, P_true = signal.freqz(b, a, worN=nper // 2 + 1, fs=FS)
    P_model = 2 / FS * np.abs(P_true) ** 2 + 1e-12
    band = (f > 3) & (f < 1000)
    worst = 0.0
    for _ in range(20):
        x = signal.lfilter(b, a, rng.standard_normal(n)) + np.sqrt(1e-12 * FS / 2) * rng.standard_normal(n)
        _, P = signal.welch(x, FS, nperseg=nper)
        r, threshold, _, _ = A.spectral_lines(P[band], P_model[band], dof)
        worst = max(worst, r / threshold)
    assert worst < 1.0
    t = np.arange(n) / FS
    x = x + 0.03 * np.std(x) * np.sin(2 * np.pi * 200.0 * t)  # a line 30 dB below the record's rms
    _, P = signal.welch(x, FS, nperseg=nper)
    r, threshold, p, i = A.spectral_lines(P[band], P_model[band], dof)
    assert r > threshold and abs(f[band][i] - 200.0) < 2.0 and p < A.FALSE_ALARM


def test_bartlett_with_the_equivalent_dof_passes_coloured_noise_and_flags_a_burst():
    rng = np.random.default_rng(5)
    b, a = signal.butter(2, [15, 60], btype="band", fs=FS)
    n, k = 55000, 8
    fails, naive = 0, 0
    for _ in range(100):
        x = signal.lfilter(b, a, rng.standard_normal(n + 5000))[5000:]
        f, P = signal.welch(x, FS, nperseg=16384)
        dof = A.equivalent_dof(P[1:], f[1] - f[0], n // k / FS)
        B, threshold, _, _ = A.variance_homogeneity(x, k, dof)
        fails += B > threshold
        naive += A.variance_homogeneity(x, k, n // k)[0] > threshold  # as if the samples were white
    assert fails <= 2 and naive > 50  # the samples' own count would reject most stationary records
    x[20000:26000] *= 2.5  # a sixth of the record at 2.5x the amplitude
    B, threshold, p, spread = A.variance_homogeneity(x, k, dof)
    assert B > threshold and p < A.FALSE_ALARM and spread > 2


# -- on the simulated rig --------------------------------------------------------------------------
def _lens_force(tmp_path, name: str, force: np.ndarray) -> RigParams:
    """PRIOR with ``force`` (N per tick from each move's start) replayed on the lens."""
    path = save_lens_force(tmp_path / f"{name}.npz", force, FS, name)
    return replace(PRIOR, disturbance=DisturbanceParams(file=str(path)))


@pytest.fixture(scope="module")
def matched():
    """The default rig, whose model the fits hold: two seeds not used to choose anything."""
    return [identify_rig(Plant(PRIOR, seed=seed), PRIOR, PLAN) for seed in (41, 42)]


@pytest.fixture(scope="module")
def cogging_and_line(tmp_path_factory):
    """5 N of cogging (10 mm pitch) and a 2 mN, 47 Hz force on the lens in every move."""
    t = np.arange(int(12 * FS)) / FS
    rig = _lens_force(tmp_path_factory.mktemp("line"), "line", 2e-3 * np.sin(2 * np.pi * 47.0 * t))
    rig = rig.updated({"coarse": {"cogging_N": 5.0}})
    return identify_rig(Plant(rig, seed=43), PRIOR, PLAN)


@pytest.fixture(scope="module")
def burst(tmp_path_factory):
    """A 13 Hz lens force of 3 mN from 0.8 to 1.6 s after each move's start (the floor record's
    first second: it comes and goes)."""
    t = np.arange(int(12 * FS)) / FS
    force = 3e-3 * np.sin(2 * np.pi * 13.0 * t) * ((t > 0.8) & (t < 1.6))
    rig = _lens_force(tmp_path_factory.mktemp("burst"), "burst", force)
    return identify_rig(Plant(rig, seed=44), PRIOR, PLAN)


def _comments(toml: str) -> dict[str, str]:
    """{dotted key: its comment} of a TOML text with one level of [tables]."""
    out, table = {}, ""
    for ln in toml.splitlines():
        if ln.startswith("["):
            table = ln.strip("[] ")
        elif "=" in ln and "#" in ln and not ln.startswith("#"):
            out[f"{table}.{ln.split('=')[0].strip()}"] = ln.split("#", 1)[1].strip()
    return out


def _verdicts(ident) -> dict[str, bool]:
    return {c.name: c.passed for c in ident.checks}


def test_every_check_passes_on_the_rig_the_model_matches(matched):
    for ident in matched:
        assert ident.completed, ident.stopped
        assert _verdicts(ident) == dict.fromkeys(CHECKS, True), [c.why() or c.figure for c in ident.checks]
        assert all(0 < c.statistic < c.threshold for c in ident.checks)


def test_cogging_and_a_lens_force_line_fail_the_checks_that_see_them(cogging_and_line):
    v = _verdicts(cogging_and_line)
    assert not v["fine FRF fit (u_f -> x_f)"] and not v["floor: lines"]
    assert not v["friction: direction-independent force"]
    assert v["coarse FRF fit, sliding (u_c -> x_c)"] and v["coarse FRF fit, at rest (u_c -> x_c)"]
    assert v["floor: stationarity"]  # a sine is stationary
    by_name = {c.name: c for c in cogging_and_line.checks}
    assert "at a 9." in by_name["friction: direction-independent force"].figure  # the 10 mm pitch
    assert "at 4" in by_name["floor: lines"].figure  # 46-48 Hz


def test_a_lens_force_that_comes_and_goes_fails_stationarity(burst):
    v = _verdicts(burst)
    assert not v["floor: stationarity"] and not v["floor: lines"]
    assert v["friction: direction-independent force"]


def test_a_failed_check_marks_its_parameters_in_the_toml_and_the_summary(cogging_and_line, matched):
    cal = calibrate(cogging_and_line)
    comment = _comments(cal.to_toml())
    for path in (*FINE_PARAMETERS, *FLOOR_PARAMETERS, *FRICTION_PARAMETERS[:4]):
        assert comment[path].startswith("identified; model inadequate: "), path
    assert comment["fine.k_N_per_m"].startswith("identified; model inadequate: fine FRF fit (u_f -> x_f): "
                                                 "residual ")
    assert comment["coarse.K_ac_N_per_V"].startswith("identified: ")
    assert comment["frame.k_N_per_m"].startswith("identified: ")
    assert "identified; model inadequate" not in calibrate(matched[0]).to_toml()
    result = {"rig": "simulated", "plan": "short", "status": "completed",
              "sim": {"estimates": cal.estimates, "adequacy": adequacy_summary(cogging_and_line),
                      "twin": {"agreement": []}}}
    lines = summary(result).splitlines()
    assert "3 of 6 checks passed" in next(ln for ln in lines if ln.startswith("adequacy"))
    assert sum(ln.startswith("  FAIL ") for ln in lines) == 3
    assert lines[-1].startswith("verdict: model inadequate (fine FRF fit (u_f -> x_f); floor: lines; "
                                "friction: direction-independent force): ")
    entry = next(a for a in result["sim"]["adequacy"] if a["name"] == "floor: lines")
    assert {"statistic", "threshold", "p_value", "passed"} <= set(entry) and entry["passed"] is False
