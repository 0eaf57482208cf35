"""Identification through the Rig interface only (dsa_mj/identification): against simulated rigs
whose parameters differ from the defaults (the prior the host assumes) by 10-20 %, with the short
plan, lock-step, fixed seeds. Targets: k, K_af, K_ac within 5 %, c within 15 %, the
frame mode's frequency within 3 %, friction mean within 10 %, floor rms within 25 %.

The simulated Plant serves as the rig (no truth is read by the identification: the session's
RigView exposes only reset/step and the measurement); the truth is read here, to check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from dsa_mj.identification.coarse import CoarsePlan
from dsa_mj.identification.fine import TWIN_FIT, FinePlan, SecondMode, fine_model, fit_fine, measure_fine
from dsa_mj.identification.friction import FrictionPlan, breakaway_starts, friction_map
from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
from dsa_mj.identification.session import Envelope, Session
from dsa_mj.identification.simulated import breakaway_force
from dsa_mj.measure.excitation import Lines, multisine, random_phases, tiled
from dsa_mj.measure.fit import fit_frf, zoh_response
from dsa_mj.measure.frf import Frf, periodic_frf
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant

PRIOR = RigParams.default()
FS = PRIOR.fs_hz


def _scaled(p: RigParams, **factors: dict[str, float]) -> RigParams:
    """p with group.field multiplied: _scaled(p, fine={"k_N_per_m": 1.15}, ...)."""
    return p.updated({g: {k: getattr(getattr(p, g), k) * v for k, v in fs.items()}
                      for g, fs in factors.items()})


FRICTION = ("mean_N", "min_N", "max_N", "std_N")
#: rig A: stiffer, less damped lens, stronger coil; weaker motor; stiffer, more damped frame (+9.5 %
#: in frequency); more floor, noisier heads, more friction. Its travel covers the whole friction rail.
RIG_A = _scaled(PRIOR, fine={"k_N_per_m": 1.15, "c_N_s_per_m": 0.85, "K_af_N_per_V": 1.12},
                coarse={"K_ac_N_per_V": 0.87}, frame={"k_N_per_m": 1.2, "c_N_s_per_m": 1.3},
                floor={"rms_m": 1.2}, sensor={"noise_std_m": 1.15}, friction=dict.fromkeys(FRICTION, 1.15))
#: rig B: the other way round, a softer and heavier frame (-12 % in frequency), a higher floor mode
RIG_B = _scaled(PRIOR, fine={"k_N_per_m": 0.88, "c_N_s_per_m": 1.18, "K_af_N_per_V": 0.85},
                coarse={"K_ac_N_per_V": 1.17}, frame={"k_N_per_m": 0.85, "m_kg": 1.1, "c_N_s_per_m": 0.8},
                floor={"rms_m": 0.85, "mode_hz": 1.15}, friction=dict.fromkeys(FRICTION, 0.85))
#: rig C (served by the UDP emulator): a third combination
RIG_C = _scaled(PRIOR, fine={"k_N_per_m": 1.2, "c_N_s_per_m": 1.1, "K_af_N_per_V": 0.9},
                coarse={"K_ac_N_per_V": 1.1}, frame={"k_N_per_m": 1.12, "c_N_s_per_m": 0.8})

RAIL_ENVELOPE = Envelope(travel_m=(PRIOR.friction.rail_min_m + 2e-3, PRIOR.friction.rail_max_m - 2e-3))


def _rel(est: float, true: float) -> float:
    return abs(est / true - 1)


@pytest.fixture(scope="module")
def ident_a():
    plant = Plant(RIG_A, seed=11)
    return identify_rig(plant, PRIOR, IdentificationPlan.short(), envelope=RAIL_ENVELOPE), plant


RIG_TIMES_B: list[float] = []  # what ident_b's on_move was called with (a progress bar's counts)


@pytest.fixture(scope="module")
def ident_b():
    plant = Plant(RIG_B, seed=12)
    return identify_rig(plant, PRIOR, IdentificationPlan.short(), on_move=RIG_TIMES_B.append), plant


def test_the_progress_count_is_the_rig_time_after_each_move_within_the_plans_bound(ident_b):
    """`dsa-mj calibrate`'s bar: after every move the rig time so far, which never passes the
    plan's upper bound (the bar's total)."""
    ident, plant = ident_b
    moves = [r.ticks / ident.records[0].fs for r in ident.records]
    np.testing.assert_allclose(RIG_TIMES_B, np.cumsum(moves), rtol=1e-12)
    assert len(RIG_TIMES_B) == len(ident.records) > 5 and RIG_TIMES_B[-1] == ident.rig_time_s
    assert ident.rig_time_s <= IdentificationPlan.short().rig_time_s(Envelope(), plant.fs)


# -- closed forms and independent paths (no MuJoCo) ---------------------------------------------
def test_zoh_response_of_a_double_integrator_is_the_closed_form():
    """Behind a ZOH, 1/s^2 sampled at Ts is Ts^2 (z + 1) / (2 (z - 1)^2) exactly."""
    f = np.array([3.0, 70.0, 900.0, 4000.0])
    H = zoh_response([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], [1.0, 0.0], f, FS)
    z = np.exp(2j * np.pi * f / FS)
    np.testing.assert_allclose(H, (z + 1) / (2 * (z - 1) ** 2) / FS**2, rtol=1e-9)


def test_the_periodic_estimate_is_the_cross_spectra_ratio_and_unbiased_in_closed_loop():
    """A discrete plant in a loop with noise at its output (which the feedback carries into u):
    mean Y / mean U equals scipy's csd ratio S_ey / S_eu with the injected e and recovers the plant
    within its standard errors."""
    n, periods = 1000, 40
    lines = Lines.band(FS, n, 40.0, 4000.0, 6)
    e = tiled(multisine(lines, 0.1, random_phases(lines.count, 3), crest_iterations=30), periods + 1)
    pa, pb = 0.95, 0.05  # the plant y[i] = pa y[i-1] + pb u[i-1] (+ noise)
    rng = np.random.default_rng(0)
    noise = signal.lfilter(*signal.butter(1, 100.0, fs=FS), rng.standard_normal(e.size)) * 0.05
    u, y, x = np.zeros(e.size), np.zeros(e.size), 0.0
    for i in range(e.size):
        if i:
            x = pa * x + pb * u[i - 1]
        y[i] = x + noise[i]
        u[i] = -5.0 * y[i] + e[i]  # the controller C = 5
    frf = periodic_frf(u, y, lines)
    H, std = frf.H, frf.H_std
    zi = np.exp(-2j * np.pi * lines.k / n)
    true = pb * zi / (1 - pa * zi)
    assert np.all(np.abs(H - true) < 4 * std) and np.all(std < 0.05 * np.abs(true))
    sl = slice(n, (periods + 1) * n)
    _, s_ey = signal.csd(e[sl], y[sl], fs=FS, window="boxcar", nperseg=n, noverlap=0, detrend=False)
    _, s_eu = signal.csd(e[sl], u[sl], fs=FS, window="boxcar", nperseg=n, noverlap=0, detrend=False)
    np.testing.assert_allclose(H, s_ey[lines.k] / s_eu[lines.k], rtol=1e-9)


def test_fit_frf_recovers_the_fine_model_within_its_standard_errors():
    rng = np.random.default_rng(4)
    f = np.geomspace(20, 2000, 40)
    k, c, K = 50.0, 0.03, 0.028
    H0 = fine_model(k, c, K, 7e-4, 1.48e-5, f, FS)
    sd = 0.01 * np.abs(H0)
    H = H0 + sd / np.sqrt(2) * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
    fit = fit_frf(lambda p, ff: fine_model(p["k"], p["c"], p["K_af"], 7e-4, 1.48e-5, ff, FS),
                  {"k": 42.0, "c": 0.035, "K_af": 0.0259}, f, H, sd, rel_floor=0.0)
    for name, true in (("k", k), ("c", c), ("K_af", K)):
        assert abs(fit.values[name] - true) < 4 * fit.std[name]
    assert 0.5 < fit.chi2_red < 2.0


def test_the_second_mode_is_the_two_mass_mover_of_models_dsa_xml():
    """The model with the mode held, sampled fast (1 MHz: the hold barely acts), against the
    continuous two-mass transfer function written out: force on the lens m_l (suspension k, c to
    the carriage), the part m_a on k_flex, c_flex; x_f the lens. Also the rigid mover's response at
    low frequency."""
    mode, fi = SecondMode.of(PRIOR), PRIOR.fine
    args = (fi.k_N_per_m, fi.c_N_s_per_m, fi.K_af_N_per_V, fi.m_f_kg, fi.tau_coil_s)
    low = np.array([10.0, 40.0, 100.0])
    np.testing.assert_allclose(fine_model(*args, low, FS, mode=mode), fine_model(*args, low, FS), rtol=1e-4)
    f = np.geomspace(10.0, 8000.0, 200)
    s = 2j * np.pi * f
    m_l, m_a, k2, c2 = fi.m_f_kg - mode.m_kg, mode.m_kg, mode.k_N_per_m, mode.c_N_s_per_m
    part = m_a * s**2 + c2 * s + k2
    H = fi.K_af_N_per_V * part / ((1 + s * fi.tau_coil_s) * (
        (m_l * s**2 + (fi.c_N_s_per_m + c2) * s + fi.k_N_per_m + k2) * part - (c2 * s + k2) ** 2))
    hold = np.exp(-1j * np.pi * f / 1e6)  # half a sample at 1 MHz
    np.testing.assert_allclose(fine_model(*args, f, 1e6, mode=mode), H * hold, rtol=2e-3)


def test_the_calibrations_fine_fit_holds_the_second_mode():
    """A noise-free u_f -> x_f of the two-mass mover at the measurement's lines: the calibration's
    fit (TWIN_FIT: the mode held, lines to 500 Hz) returns k, c, K_af exactly."""
    plan = FinePlan()
    f = Lines.band(FS, plan.period, *plan.band_hz, plan.per_octave).f_hz
    fi = RIG_A.fine
    H = fine_model(fi.k_N_per_m, fi.c_N_s_per_m, fi.K_af_N_per_V, fi.m_f_kg, fi.tau_coil_s, f, FS,
                   mode=SecondMode.of(RIG_A))
    twin = fit_fine(RIG_A, Frf(f, H, 1e-3 * np.abs(H)), np.zeros(f.size), np.zeros(f.size), **TWIN_FIT)
    for est, true in ((twin.k, fi.k_N_per_m), (twin.c, fi.c_N_s_per_m), (twin.K_af, fi.K_af_N_per_V)):
        assert _rel(est.value, true) < 1e-6


def test_on_an_accurately_integrated_rig_the_calibrations_fit_reads_k_and_the_papers_does_not():
    """The same closed-loop measurement (rig C integrated at 10 substeps, so its 6 kHz mode is the
    physics', not the 2-substep integrator's; seed 13, not one the fit was chosen on) fitted both
    ways: the paper's fit (2) to 2 kHz reads k > 1 % high, the calibration's (TWIN_FIT) within 0.5 %
    (measured on seeds 1-2 of the default rig: +1.4 % and -0.05..-0.17 %)."""
    rig = replace(RIG_C, substeps=10)
    session = Session(Plant(rig, seed=13), PRIOR, Envelope(travel_m=(0.02, 0.08)))
    try:
        frf, S, S_std = measure_fine(session, FinePlan(periods=4))
    finally:
        session.close()
    paper = fit_fine(PRIOR, frf, S, S_std)
    twin = fit_fine(PRIOR, frf, S, S_std, **TWIN_FIT)
    assert _rel(paper.k.value, rig.fine.k_N_per_m) > 0.01
    assert _rel(twin.k.value, rig.fine.k_N_per_m) < 0.005


# -- the targets on two rigs, plant as the rig ---------------------------------------------------
@pytest.mark.parametrize("which", ["a", "b"])
def test_identification_meets_the_targets(which, ident_a, ident_b):
    ident, plant = ident_a if which == "a" else ident_b
    rig = plant.params
    assert ident.completed, ident.stopped
    fi, co, fl, fr = ident.fine, ident.coarse, ident.floor, ident.friction
    assert _rel(fi.k.value, rig.fine.k_N_per_m) < 0.05
    assert _rel(fi.K_af.value, rig.fine.K_af_N_per_V) < 0.05
    assert _rel(fi.c.value, rig.fine.c_N_s_per_m) < 0.15
    assert _rel(co.K_ac.value, rig.coarse.K_ac_N_per_V) < 0.05
    assert _rel(co.mode_hz.value, rig.frame.mode_hz) < 0.03
    assert _rel(fl.rms.value, rig.floor.rms_m) < 0.25
    # friction: against the parameter where the travel covers the rail (rig A), else against the
    # rail's true friction under the measured stretch (what a travel shorter than the rail sees)
    truth = np.array([plant.friction_map.breakaway_N(x) for x in fr.x_m])
    ref = rig.friction.mean_N if which == "a" else truth.mean()
    assert _rel(fr.mean_N, ref) < 0.10
    assert np.sqrt(np.mean((fr.friction_N - truth) ** 2)) < 0.05 * rig.friction.mean_N  # the map itself
    # the other quantities, to their own honest bounds
    assert _rel(co.zeta.value, rig.frame.zeta) < 0.1
    assert _rel(co.frame_mass.value, rig.frame.m_kg) < 0.05
    assert _rel(fl.noise_std.value, rig.sensor.noise_std_m) < 0.1
    assert _rel(co.value("k_ps"), rig.coarse.k_presliding_N_per_m) < 0.05
    s = ident.sensitivity
    assert s.db_at(40.0) < -60.0 and s.db_at(80.0) < -40.0  # Fig. 8's bounds on every test rig


def test_sensitivity_by_input_and_by_output_injection_agree(ident_b):
    """The fine run's S = u_f / e (input injection) and the output-injection run at 80 Hz and up."""
    ident, _ = ident_b
    fi, se = ident.fine, ident.sensitivity
    for f in (80.0, 200.0, 500.0, 1000.0):
        s_in = fi.S[int(np.argmin(np.abs(fi.f_hz - f)))]
        s_out = se.S[int(np.argmin(np.abs(se.f_hz - f)))]
        assert abs(20 * np.log10(abs(s_in / s_out))) < 1.0


def test_breakaway_from_starts_agrees_with_the_push_test(ident_a):
    """On the pure-Coulomb rig: starts read the push test's breakaway (motor off, force ramp) at the
    same positions, and so does the sliding map there (static = sliding)."""
    ident, plant = ident_a
    fr = ident.friction
    push = np.array([breakaway_force(Plant(plant.params, seed=plant.seed), float(x)) for x in fr.start_x_m])
    assert np.all(np.abs(fr.breakaway_N / push - 1) < 0.06)
    assert np.all(np.abs(fr.sliding_at_starts_N / push - 1) < 0.06)


def test_a_stribeck_rig_shows_sliding_below_breakaway():
    """Sliding friction 80 % of static (Stribeck): the map reads 0.8 x the push test, the starts
    read the push test, so breakaway / sliding ~ 1.25."""
    rig = PRIOR.updated({"friction": {"coulomb_ratio": 0.8}})
    plant = Plant(rig, seed=5)
    from dsa_mj.identification.session import Session

    s = Session(plant, PRIOR, Envelope(travel_m=(0.02, 0.06)))
    plan = FrictionPlan(speed_m_per_s=0.05, starts=3)
    fmap = breakaway_starts(s, friction_map(s, rig.coarse.K_ac_N_per_V, plan=plan), plan)
    push = np.array([breakaway_force(Plant(rig, seed=5), float(x)) for x in fmap.start_x_m])
    assert np.all(np.abs(fmap.breakaway_N / push - 1) < 0.06)
    assert np.all(np.abs(fmap.sliding_at_starts_N / (0.8 * push) - 1) < 0.06)
    assert 1.15 < fmap.breakaway_to_sliding < 1.35


# -- through the UDP emulator in lock-step ---------------------------------------------------------
def test_identification_through_the_emulator_in_lockstep():
    from hw.driver import UdpRig
    from hw.emulator import Emulator
    from hw.safety import SupervisedRig

    plan = IdentificationPlan(fine=FinePlan(periods=4), coarse=CoarsePlan(periods=3, rest_periods=3),
                              steps=("fine", "coarse", "rest"))
    served = Plant(RIG_C, seed=13)
    with Emulator(served) as em:
        rig = SupervisedRig(UdpRig(*em.address, key=em.key, params=PRIOR, allow_arm=True, timeout_s=5.0))
        ident = identify_rig(rig, PRIOR, plan, arm=True)
        assert not em.armed and em.applied == (0.0, 0.0)  # left disarmed at 0 V
    assert ident.completed, ident.stopped
    assert _rel(ident.fine.k.value, RIG_C.fine.k_N_per_m) < 0.05
    assert _rel(ident.fine.K_af.value, RIG_C.fine.K_af_N_per_V) < 0.05
    assert _rel(ident.fine.c.value, RIG_C.fine.c_N_s_per_m) < 0.15
    assert _rel(ident.coarse.K_ac.value, RIG_C.coarse.K_ac_N_per_V) < 0.05
    assert _rel(ident.coarse.mode_hz.value, RIG_C.frame.mode_hz) < 0.03


# -- stops: one-line reason, every measurement kept, rig left at 0 V -------------------------------
SHORT = IdentificationPlan(fine=FinePlan(periods=2), sensitivity_periods=2, steps=("fine", "sensitivity"))


def test_a_rig_that_trips_mid_sequence_stops_it_and_keeps_the_records():
    from hw.driver import UdpRig
    from hw.emulator import Emulator
    from hw.faults import Fault, FaultKind
    from hw.safety import SupervisedRig

    served = Plant(PRIOR, seed=1)
    with Emulator(served, faults=[Fault(FaultKind.AMP_FAULT, 3000, 0)]) as em:
        rig = SupervisedRig(UdpRig(*em.address, key=em.key, params=PRIOR, allow_arm=True, timeout_s=5.0))
        ident = identify_rig(rig, PRIOR, SHORT, arm=True)
        assert not em.armed and em.applied == (0.0, 0.0)
    assert ident.stopped is not None and "\n" not in ident.stopped
    assert "amplifier fault" in ident.stopped and ident.stopped.startswith("fine FRF")
    assert len(ident.records) == 1 and 2900 < ident.records[0].ticks < 3100
    assert np.all(np.isfinite(ident.records[0]["x_f"]))
    assert ident.fine is None


def test_a_rig_that_does_not_answer_stops_with_one_line():
    from hw.driver import UdpRig
    from hw.safety import SupervisedRig

    with __import__("socket").socket(__import__("socket").AF_INET, __import__("socket").SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rig = SupervisedRig(UdpRig("127.0.0.1", port, key=bytes(32), params=PRIOR, allow_arm=True,
                               reset_timeout_s=0.3))
    ident = identify_rig(rig, PRIOR, SHORT, arm=True)
    assert ident.stopped is not None and "\n" not in ident.stopped and "RESET" in ident.stopped


def test_a_rig_that_may_not_arm_stops_with_one_line():
    from hw.driver import UdpRig
    from hw.emulator import Emulator
    from hw.safety import SupervisedRig

    with Emulator(Plant(PRIOR, seed=1)) as em:
        rig = SupervisedRig(UdpRig(*em.address, key=em.key, params=PRIOR, allow_arm=False, timeout_s=5.0))
        ident = identify_rig(rig, PRIOR, SHORT, arm=True)
    assert ident.stopped is not None and "--arm" in ident.stopped and "\n" not in ident.stopped


class _InterruptedPlant(Plant):
    """One Ctrl-C at a given tick of its second move (its construction resets once too)."""

    at = 2500

    def reset(self, x_c0=0.0):
        self.sessions = getattr(self, "sessions", 0) + 1
        return super().reset(x_c0)

    def kernel_arrays(self):
        return None  # its step must run: the Python engine only

    def step(self, u_f, u_c):
        if self.sessions == 3 and self.tick == self.at and not getattr(self, "fired", False):
            self.fired = True
            raise KeyboardInterrupt
        return super().step(u_f, u_c)


def test_ctrl_c_ends_the_sequence_keeping_every_measurement():
    ident = identify_rig(_InterruptedPlant(PRIOR, seed=2), PRIOR, SHORT)
    assert ident.stopped.startswith("fine-loop sensitivity") and "interrupted" in ident.stopped
    assert ident.fine is not None  # the first step completed and was analysed
    assert ident.records[1].ticks == _InterruptedPlant.at + 1  # ticks 0..at: u[at] was computed
    assert _rel(ident.fine.k.value, PRIOR.fine.k_N_per_m) < 0.05


class _DriftingHeads:
    """A rig whose x_c reading runs off (a bad head): the guard must stop the move and zero it."""

    def __init__(self, inner):
        self.inner, self.fs, self.tick, self.commands = inner, inner.fs, 0, []

    def reset(self, x_c0=0.0):
        return self.inner.reset(x_c0)

    def step(self, u_f, u_c):
        self.commands.append((u_f, u_c))
        y = self.inner.step(u_f, u_c)
        y.x_c += 1e-6 * y.tick  # +1 um per tick
        y.x_f += 1e-6 * y.tick
        return y

    def rehome(self):
        self.inner.rehome()

    def close(self):
        self.inner.close()


def test_the_guard_stops_a_move_that_leaves_the_travel():
    rig = _DriftingHeads(Plant(PRIOR, seed=3))
    envelope = Envelope(travel_m=(0.0499, 0.0501), travel_margin_m=1e-4)
    ident = identify_rig(rig, PRIOR, SHORT, envelope=envelope)
    assert "left the travel" in ident.stopped and "\n" not in ident.stopped
    assert rig.commands[-1] == (0.0, 0.0)  # parked at 0 V
    assert 190 < ident.records[0].ticks < 210  # 0.2 mm at 1 um per tick


def test_a_plan_beyond_the_envelope_is_refused_before_any_move():
    with pytest.raises(ValueError, match="rig time"):
        identify_rig(Plant(PRIOR), PRIOR, IdentificationPlan.full(),
                     envelope=replace(Envelope(), max_total_s=5.0))
