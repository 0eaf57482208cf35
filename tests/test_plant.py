"""The simulated rig against closed-form physics (short horizons, fixed seeds)."""

from __future__ import annotations

import math
from dataclasses import replace

import control as ct
import numpy as np
import pytest

from dsa_mj.design.params import NominalModel
from dsa_mj.identification.simulated import breakaway_force, steady_state_frf
from dsa_mj.params import ConfigError, RigParams
from dsa_mj.sim.plant import Plant, PlantDof, PlantOptions

RIG = RigParams.default()
IDEAL = PlantOptions(floor=False, sensor_noise=False, quantise=False)


def run(plant: Plant, n: int, u_f: float = 0.0, u_c: float = 0.0) -> np.ndarray:
    """x_f measured over n ticks."""
    return np.array([plant.step(u_f, u_c).x_f for _ in range(n)])


def test_model_compiles_and_steps_without_warnings():
    p = Plant(seed=1)
    run(p, 400, u_f=0.01, u_c=0.05)  # 20 ms
    p.check_healthy()
    assert p.warnings() == {}
    assert p.tick == 400


def test_identical_seeds_identical_traces_and_different_seeds_differ():
    a, b, c = Plant(seed=7), Plant(seed=7), Plant(seed=8)
    xa, xb, xc = run(a, 400), run(b, 400), run(c, 400)
    np.testing.assert_array_equal(xa, xb)
    assert not np.array_equal(xa, xc)
    np.testing.assert_array_equal(a.friction_map.F_knots, b.friction_map.F_knots)
    a.reset()
    np.testing.assert_array_equal(run(a, 400), xb)  # reset replays the same seeded processes


def test_default_substeps_and_mjcf_match_the_paper():
    """The MJCF holds the paper's values (Table 1, Sec. 2, 3.1); derived modes where they belong."""
    assert RIG.fs_hz == 20000.0
    assert RIG.fine.m_f_kg == pytest.approx(0.7e-3, rel=1e-4)
    assert RIG.fine.k_N_per_m == 42.0 and RIG.fine.c_N_s_per_m == pytest.approx(3.5e-2)
    assert RIG.fine.K_af_N_per_V == pytest.approx(2.59e-2)
    assert RIG.coarse.K_ac_N_per_V == 51.0 and RIG.coarse.F_max_N == 250.0
    assert RIG.coarse.m_c_kg == pytest.approx(8.5)
    assert RIG.fine.stroke_m == 1e-3
    assert RIG.frame.mode_hz == pytest.approx(240.0, rel=0.01)
    assert RIG.fine.mode2_hz == pytest.approx(6000.0, rel=0.02)


def test_coil_lag_is_L_over_R():
    """Voltage amplifier into the coil: F_f(t) = K_af u (1 - exp(-(t - d)/tau)), tau = 71 uH / 4.8 ohm,
    for a step of u commanded at t = 0 and applied at the command delay d (the timing contract)."""
    tau_paper = 71e-6 / 4.8
    assert RIG.fine.tau_coil_s == pytest.approx(tau_paper, rel=1e-3)
    p = Plant(options=IDEAL)
    u = 1.0
    forces = []
    for _ in range(3):
        p.step(u, 0.0)
        forces.append(p.truth.F_f)
    t = np.arange(1, 4) * p.ts - RIG.delay_s
    assert RIG.delay_s == pytest.approx(p.ts / 2)
    expected = RIG.fine.K_af_N_per_V * u * (1 - np.exp(-t / tau_paper))
    np.testing.assert_allclose(forces, expected, rtol=2e-3)


def _direct_mujoco_trace(rig: RigParams, commands: np.ndarray) -> np.ndarray:
    """qpos after each tick of the timing contract written out with MuJoCo's Python bindings: the first
    delay_substeps physics steps with the DAC holding u[n-1], the rest with u[n] (ideal options, no
    DAC quantisation or range: commands within +-1 V)."""
    import mujoco

    from dsa_mj.sim.plant import build_model

    m = build_model(rig)
    d = mujoco.MjData(m)
    m.dof_frictionloss[PlantDof.BEARING_SLIP] = 0.0  # friction off, as Plant with IDEAL options
    mujoco.mj_forward(m, d)
    fine, coarse = m.actuator("fine_coil").id, m.actuator("coarse_motor").id
    out = []
    for u_f, u_c in commands:
        for _ in range(rig.delay_substeps):
            mujoco.mj_step(m, d)
        d.ctrl[fine], d.ctrl[coarse] = u_f, u_c
        for _ in range(rig.substeps - rig.delay_substeps):
            mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.array(out)


@pytest.mark.parametrize("delay_ticks", [0.0, 0.5])
def test_plant_applies_the_command_at_the_delay_bit_for_bit(delay_ticks):
    """The compiled plant against the timing contract stepped through the bindings: identical qpos
    (delay_ticks = 0: u[n] applied at n Ts, the d = 0 plant; 0.5: the first of the 2 substeps holds
    u[n-1]). The two delays differ from the first changed command on."""
    rig = replace(RIG, delay_ticks=delay_ticks)
    ideal = replace(IDEAL, friction=False)
    commands = np.random.default_rng(5).uniform(-1.0, 1.0, (60, 2))
    expected = _direct_mujoco_trace(rig, commands)
    p = Plant(rig, options=ideal)
    got = []
    for u_f, u_c in commands:
        p.step(u_f, u_c)
        got.append(p.data.qpos.copy())
        assert (p.truth.u_f, p.truth.u_c) == (u_f, u_c)  # the DAC at the end of the tick: u[n]
    np.testing.assert_array_equal(np.array(got), expected)
    other = _direct_mujoco_trace(replace(RIG, delay_ticks=0.5 - delay_ticks), commands)
    assert not np.array_equal(other[0], expected[0])


def test_command_delay_must_be_below_one_tick():
    assert RIG.delay_substeps == 1 and RIG.substeps == 2
    with pytest.raises(ConfigError):  # 0.5 Ts on one physics step per tick is not whole
        replace(RIG, substeps=1)


def _fine_frf_deviation(substeps: int) -> tuple[float, float, float]:
    """Largest deviation up to 2 kHz of the simulated u_f -> x_f from K_af P_f(s) (4) with the coil
    lag, sampled by the DAC's ZOH (the exact sampled-data model): (dB, deg, dB vs bare K_af P_f)."""
    pm = NominalModel.from_rig(RIG)
    s = ct.tf("s")
    kpf = pm.K_af / (pm.m_f * s**2 + pm.c * s + pm.k)
    sampled = ct.c2d(kpf / (1 + RIG.fine.tau_coil_s * s), RIG.ts_s, "zoh")
    p = Plant(replace(RIG, substeps=substeps, delay_ticks=0.0), options=IDEAL)  # the model has no delay
    f, H = steady_state_frf(p, "u_f", "x_f", np.geomspace(20, 2000, 14), period_s=0.05,
                            amplitude=0.02, settle_periods=10)
    Hd = np.array([sampled(np.exp(2j * np.pi * fi * RIG.ts_s)) for fi in f])
    Hc = np.array([kpf(2j * np.pi * fi) for fi in f])
    return (float(np.max(np.abs(20 * np.log10(np.abs(H / Hd))))),
            float(np.max(np.abs(np.degrees(np.angle(H / Hd))))),
            float(np.max(np.abs(20 * np.log10(np.abs(H / Hc))))))


def test_fine_frf_matches_model_to_2khz():
    """The fidelity bound is 0.5 dB / 5 deg; the default substeps reach 0.06 dB / 2.5 deg, so hold
    them to 0.15 dB / 3.5 deg, and the bare model's magnitude to 0.5 dB."""
    db, deg, db_bare = _fine_frf_deviation(RIG.substeps)
    assert db < 0.15 and deg < 3.5
    assert db_bare < 0.5


def test_delayed_plant_frf_is_the_designs_delayed_hold_model():
    """u_f -> x_f of the default rig (d = Ts/2) against the design's exact fractional-delay ZOH model
    (dsa_mj/design/lti.py): within the same bounds as the d = 0 plant against the plain hold; against
    the plain hold it is off by the delay's phase, 360 f d = 18 deg at 2 kHz."""
    from dsa_mj.design import fine_plant_sampled, freq_response

    pm = NominalModel.from_rig(RIG)
    model = fine_plant_sampled(pm, RIG.ts_s, RIG.fine.tau_coil_s, RIG.delay_s)
    plain = fine_plant_sampled(pm, RIG.ts_s, RIG.fine.tau_coil_s)
    f, H = steady_state_frf(Plant(RIG, options=IDEAL), "u_f", "x_f", np.geomspace(20, 2000, 8),
                            period_s=0.05, amplitude=0.02, settle_periods=10)
    r = H / freq_response(model, f)
    assert np.max(np.abs(20 * np.log10(np.abs(r)))) < 0.15 and np.max(np.abs(np.degrees(np.angle(r)))) < 3.5
    lag = -np.degrees(np.angle(H / freq_response(plain, f)))
    assert lag[-1] == pytest.approx(360 * f[-1] * RIG.delay_s, abs=3.5)


def test_one_substep_is_not_enough():
    """Why the MJCF uses 2 substeps: at 1 the response is 8.6 deg off by 2 kHz."""
    assert RIG.substeps >= 2
    _, deg, _ = _fine_frf_deviation(1)
    assert deg > 5.0


def test_coarse_frf_is_a_mass_line_below_100hz():
    """u_c -> x_c against K_ac P_c(s) = K_ac/(m_c s^2) (5), (7), friction off (it is tested below)."""
    p = Plant(options=replace(IDEAL, friction=False))
    f, H = steady_state_frf(p, "u_c", "x_c", np.geomspace(10, 100, 8), period_s=0.1,
                            amplitude=0.02, settle_periods=5, detrend=True)
    model = RIG.coarse.K_ac_N_per_V / (RIG.coarse.m_c_kg * (2j * np.pi * f) ** 2)
    assert np.max(np.abs(20 * np.log10(np.abs(H / model)))) < 1.0
    assert np.max(np.abs(np.degrees(np.angle(H / model)))) < 5.0


def test_friction_sticks_below_breakaway_without_creep():
    """Half the breakaway force, held: the rolling elements (the dry-friction dof) do not move, and
    once the elastic pre-sliding transient has died the carriage does not creep either."""
    p = Plant(seed=3, options=IDEAL)
    x0 = 0.02
    F_s = p.friction_map.breakaway_N(x0)
    p.reset(x_c0=x0)
    for n in range(4000):  # ramp to half the breakaway force in 200 ms (slow for the ~50 Hz
        p.push(0.5 * F_s * min(1.0, n / 4000))  # pre-sliding mode), then hold
        p.step(0.0, 0.0)
    run(p, 8000)  # 0.4 s: the pre-sliding contact (zeta 0.2 at ~50 Hz) and the frame settle
    slip = p.data.qpos[p.slip_dof]
    x_start = p.truth.x_c
    run(p, 1000)  # 50 ms at half the breakaway force
    assert abs(p.data.qpos[p.slip_dof] - slip) < 1e-10  # the bearing sticks: < 0.1 nm
    assert abs(p.truth.x_c - x_start) < 1e-9  # no creep of the carriage: < 1 nm in 50 ms


@pytest.mark.parametrize("ratio", [1.0, 0.8])
def test_friction_slips_at_breakaway_within_5_percent(ratio):
    p = Plant(RIG.updated({"friction": {"coulomb_ratio": ratio}}), seed=3, options=IDEAL)
    for x0 in (-0.005, 0.031, 0.077):
        measured = breakaway_force(p, x0)
        assert measured == pytest.approx(p.friction_map.breakaway_N(x0), rel=0.05)


#: a rig whose bearings break away at 100-250 N (Fig. 6's law scaled): below its motor's 250 N
STRONG_FRICTION = {"friction": {"min_N": 50.0, "mean_N": 150.0, "max_N": 240.0, "std_N": 40.0}}


def test_push_test_goes_up_to_the_motor_force():
    """Before: the push gave up at 100 N (nan), so `dsa-mj run friction` raised RuntimeError for any
    rig with a breakaway above it, though within the motor's force (check_consistency's bound)."""
    rig = RIG.updated(STRONG_FRICTION)
    c = rig.coarse
    assert rig.coarse_force_N == min(c.F_max_N, c.K_ac_N_per_V * min(c.u_max_V, rig.dac.range_V)) == 250.0
    assert RIG.updated({"coarse": {"K_ac_N_per_V": 20.0}}).coarse_force_N == 200.0  # the driver's range
    p = Plant(rig, seed=3, options=IDEAL)
    k_ps = c.k_presliding_N_per_m
    x0 = max(p.friction_map.x_knots[:60], key=p.friction_map.breakaway_N)  # the strongest of 60 knots
    measured = breakaway_force(p, float(x0))
    # the carriage slips where the pre-sliding contact has carried it, F / k_presliding further
    # (0.2 mm at 200 N: the map varies over that), and the gauge reads high by ~sqrt(2 m_c v rate)
    # = 0.4 N (breakaway_force)
    assert 100.0 < measured < rig.coarse_force_N
    assert measured == pytest.approx(p.friction_map.breakaway_N(x0 + measured / k_ps), rel=0.01)
    assert math.isnan(breakaway_force(p, float(x0), f_limit_N=100.0))  # the old cap: not slid by then


@pytest.mark.parametrize("ratio", [1.0, 0.8])
def test_sliding_friction_is_the_coulomb_level(ratio):
    """Sec. 3.4's static + Coulomb model: sliding well above the Stribeck velocity, the bearing
    resists with coulomb_ratio x the breakaway force, against the motion."""
    rig = RIG.updated({"friction": {"coulomb_ratio": ratio}})
    p = Plant(rig, seed=4, options=IDEAL)
    x0 = 0.04
    push = 1.3 * p.friction_map.breakaway_N(x0)
    p.reset(x_c0=x0)
    p.push(push)
    run(p, 600)  # 30 ms: broken away and sliding at ~10 mm/s, ~30 Stribeck velocities
    t = p.truth
    expected = ratio * p.friction_map.breakaway_N(t.x_c)
    assert t.v_c > 20 * rig.friction.stribeck_velocity_m_per_s
    assert t.d_c == pytest.approx(-expected, rel=0.02)


@pytest.mark.parametrize("seed, x0", [(3, 0.05), (5, 0.012), (8, 0.093)])
def test_friction_has_elastic_micrometre_presliding(seed, x0):
    """Below breakaway the carriage deflects elastically (um scale) and springs back on release."""
    p = Plant(seed=seed, options=IDEAL)
    F = 0.5 * p.friction_map.breakaway_N(x0)
    p.reset(x_c0=x0)
    for n in range(4000):  # 0.2 s ramp to half the breakaway force, then 0.2 s hold
        p.push(F * min(1.0, n / 2000))
        p.step(0.0, 0.0)
    deflection = p.truth.x_c - x0
    k_ps = RIG.coarse.k_presliding_N_per_m
    assert deflection == pytest.approx(F / k_ps, rel=0.05)
    # micrometre scale: between 0.1 um and the pre-rolling range at the largest breakaway force
    assert 1e-7 < deflection <= RIG.friction.max_N / k_ps
    for n in range(4000):
        p.push(F * max(0.0, 1 - n / 2000))
        p.step(0.0, 0.0)
    assert abs(p.truth.x_c - x0) < 0.02 * deflection  # elastic: it returns


def test_end_stop_holds():
    p = Plant(options=IDEAL)
    run(p, 600, u_f=RIG.fine.u_max_V)  # full force against the stop for 30 ms
    rel = p.truth.x_f - p.truth.x_c
    assert RIG.fine.stroke_m * 0.999 < rel < RIG.fine.stroke_m + 1e-6
    assert p.fine_at_end_stop
    assert p.warnings() == {}


def test_lock_loss_above_max_speed_and_rehome():
    p = Plant(options=IDEAL)
    i_fine = int(PlantDof.FINE)
    p.data.qvel[i_fine] = 0.39
    assert p.step(0.0, 0.0).lock_f
    p.reset()
    p.data.qvel[i_fine] = 0.41
    y = p.step(0.0, 0.0)
    assert not y.lock_f
    frozen = y.x_f
    for _ in range(20):
        y = p.step(0.0, 0.0)
    assert not y.lock_f and y.x_f == frozen  # stays down, count frozen, until re-homed
    p.rehome()
    assert p.step(0.0, 0.0).lock_f


def test_interferometer_quantisation_is_1_25_nm():
    p = Plant(options=PlantOptions(floor=False, sensor_noise=False, quantise=True))
    res = RIG.sensor.resolution_m
    assert res == 1.25e-9
    xs = run(p, 200, u_f=1e-3)  # a slow drift of the lens through many counts
    counts = xs / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    truth_err = abs(p.truth.x_f - xs[-1])
    assert truth_err <= res / 2 + 1e-15
    assert len(np.unique(xs)) > 3


def test_dac_quantises_commands():
    p = Plant(options=PlantOptions(floor=False, sensor_noise=False, quantise=True))
    lsb = 20.0 / 2**16
    p.step(0.123456, -0.0001)
    t = p.truth
    assert t.u_f / lsb == pytest.approx(round(t.u_f / lsb), abs=1e-9)
    assert abs(t.u_f - 0.123456) <= lsb / 2
    assert t.u_c == 0.0  # below half an LSB


def test_coarse_force_is_limited_to_250_N():
    p = Plant(options=replace(IDEAL, friction=False))
    p.step(0.0, 9.0)  # 9 V * 51 N/V = 459 N asked
    assert p.truth.F_c == pytest.approx(RIG.coarse.F_max_N)


def test_config_round_trip_and_clear_errors(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(RIG.to_toml())
    assert RigParams.from_toml(path) == RIG
    path.write_text("[frame]\nm_kg = 50.0\n")
    changed = RigParams.from_toml(path)
    assert changed.frame.m_kg == 50.0 and changed.fine == RIG.fine
    path.write_text("[fine]\nk_N_per_m = -3.0\n")
    with pytest.raises(ConfigError, match=r"fine\.k_N_per_m.*allowed range \[0, 10000\]"):
        RigParams.from_toml(path)
    path.write_text("[fine]\nstiffness = 3.0\n")
    with pytest.raises(ConfigError, match=r"unknown key 'fine\.stiffness'"):
        RigParams.from_toml(path)
    path.write_text("substeps = 2.5\n")
    with pytest.raises(ConfigError, match="integer"):
        RigParams.from_toml(path)
    path.write_text("[fine\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        RigParams.from_toml(path)


def test_config_override_reaches_the_physics():
    stiff = RIG.updated({"fine": {"k_N_per_m": 84.0}})
    p = Plant(stiff, options=IDEAL)
    assert p.model.jnt_stiffness[p.model.joint("fine").id] == 84.0
    u = 0.1
    run(p, 4000, u_f=u)  # 0.2 s: the 55 Hz, zeta 0.07 suspension settles
    assert p.truth.x_f - p.truth.x_c == pytest.approx(RIG.fine.K_af_N_per_V * u / 84.0, rel=0.02)


def test_floor_vibration_is_seeded_and_low_frequency():
    from dsa_mj.sim.disturbance import FloorVibration

    a = FloorVibration(RIG.floor, RIG.fs_hz, np.random.default_rng(1))
    b = FloorVibration(RIG.floor, RIG.fs_hz, np.random.default_rng(1))
    xa = np.array([a.next()[0] for _ in range(40000)])
    xb = np.array([b.next()[0] for _ in range(40000)])
    np.testing.assert_array_equal(xa, xb)
    assert np.std(xa) == pytest.approx(RIG.floor.rms_m, rel=0.35)  # 2 s of a ~20 Hz process
    spectrum = np.abs(np.fft.rfft(xa)) ** 2
    f = np.fft.rfftfreq(len(xa), 1 / RIG.fs_hz)
    assert spectrum[f < 80].sum() / spectrum.sum() > 0.95
    assert math.isfinite(xa.sum())


@pytest.mark.parametrize("cycles, sign", [(5.25, 1.0), (5.75, -1.0)])
def test_cogging_force_accelerates_the_free_carriage_as_its_law_says(cycles, sign):
    pitch, amplitude = 0.01, 10.0
    rig = replace(RIG, coarse=replace(RIG.coarse, cogging_N=amplitude, cogging_pitch_m=pitch))
    p = Plant(rig, options=replace(IDEAL, friction=False))
    x0 = cycles * pitch  # sin(2 pi x0 / pitch) = sign: the force is +-A there
    p.reset(x_c0=x0)
    ticks = 200  # 10 ms: the carriage moves ~60 um, the force changes by < 0.1 %
    for _ in range(ticks):
        p.step(0.0, 0.0)
    t = ticks / p.fs
    expected = 0.5 * sign * amplitude / (rig.coarse.m_c_kg + rig.fine.m_f_kg) * t**2
    assert p.truth.x_c - x0 == pytest.approx(expected, rel=0.01)


def test_no_cogging_by_default():
    assert RIG.coarse.cogging_N == 0.0
    p = Plant(options=replace(IDEAL, friction=False))
    p.reset(x_c0=0.0525)
    for _ in range(200):
        p.step(0.0, 0.0)
    assert abs(p.truth.x_c - 0.0525) < 1e-12


def test_quantised_signals_have_no_negative_zero():
    # 0.3 nm noise against a 1.25 nm LSB: about half the samples at rest round to zero from below
    p = Plant(RIG, seed=0, options=PlantOptions(floor=False, friction=True))
    x = np.array([p.step(-1e-9, 0.0).x_f for _ in range(400)])  # a DAC code rounding to -0 too
    zeros = x[x == 0.0]
    assert zeros.size > 50
    assert not np.signbit(zeros).any()
    assert p.truth.u_f == 0.0 and not np.signbit(p.truth.u_f)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_refused(bad):
    p = Plant(RIG, options=IDEAL)
    with pytest.raises(ValueError, match="not finite"):
        p.step(bad, 0.0)
    with pytest.raises(ValueError, match="not finite"):
        p.step(0.0, bad)
    assert p.tick == 0 and p.warnings() == {}


def test_a_refill_cut_short_is_finished_before_the_next_step():
    from dsa_mj.sim.plant import PlantState

    p = Plant(RIG, seed=5)
    for _ in range(3):
        p.step(0.0, 0.0)
    _, _, st, blk, *_ = p.kernel_arrays()
    st[PlantState.BLOCK_INDEX] = blk.shape[1]  # as if Ctrl-C hit between the step and its refill
    y = p.step(0.0, 0.0)
    assert 0 <= st[PlantState.BLOCK_INDEX] < blk.shape[1] and math.isfinite(y.x_f)
