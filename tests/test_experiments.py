"""Every registered experiment in smoke mode, the list taken from the registry (as dm_control's tests
run every task of its suite): the result-file contract, the report rows its checks name, and the
physics each one measures, sane even on a short record. Then what the run layer guarantees: the
recordings tick at the rig's sampling rate, and a design configuration changes the controllers,
not the plant."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from record_checks import assert_db_si, assert_series_views_name_their_units, assert_si

from dsa_mj.loop import StopReason
from dsa_mj.params import ConfigError, RigParams
from dsa_mj.record import read_recording
from dsa_mj.units import KINDS
from experiments import fast_positioning as fp
from experiments.common import RunOptions
from experiments.registry import SUITE
from experiments.run import execute_experiment, run_experiment

RIG = RigParams.default()
RESULT_KEYS = {"experiment", "paper", "description", "seed", "smoke", "design", "controller", "versions",
               "wall_time_s", "sim", "checks", "notes", "status", "runs", "provenance"}
CHECK_KEYS = {"row", "name", "paper", "sim", "unit", "tolerance", "pass", "status"}
TABLE2_KEYS = ("settling_30nm_s", "settling_10nm_s", "positioning_30nm_s", "positioning_10nm_s",
               "static_pp_m", "max_abs_error_motion_m", "max_abs_rel_m", "kf_error_static_m",
               "kf_error_motion_m", "max_speed_m_per_s", "max_force_N")
DYNAMIC = [e.name for e in SUITE if e.dynamic]


def _options(out, **kw) -> RunOptions:
    return RunOptions(seed=0, smoke=True, out=out, rerun="save", quiet=True, **kw)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """smoke(name) -> (out folder, ExperimentRun): each experiment's smoke run, once per module, with
    its recording (OUT/NAME/recording.rrd)."""
    runs = {}

    def get(name: str):
        if name not in runs:
            out = tmp_path_factory.mktemp(name)
            runs[name] = (out, execute_experiment(name, _options(out)))
        return runs[name]

    return get


# -- every experiment -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", SUITE.names())
def test_every_experiment_writes_the_result_contract(smoke, name):
    out, run = smoke(name)
    result = run.result
    assert json.loads((out / name / "result.json").read_text()) == result
    assert set(result) == RESULT_KEYS
    declared = SUITE[name]
    assert result["experiment"] == name and result["paper"] == declared.paper
    assert result["description"] == declared.description
    assert result["smoke"] is True and result["seed"] == 0 and result["design"] == "rig"
    assert result["status"] == "complete" and not (out / f"{name}.interrupted").exists()
    # how each loop run (ctx.simulate) ended: the recording's runs, or the trials of a repeated move
    assert all(r in declared.runs or re.fullmatch(r"trial_\d+", r) for r in result["runs"]), result["runs"]
    if name in ("control_comparison", "fast_positioning"):  # theirs all go through ctx.simulate
        assert set(result["runs"]) == set(declared.runs)
    assert result["checks"]
    for c in result["checks"]:
        assert CHECK_KEYS <= set(c) <= CHECK_KEYS | {"note", "kind"} and isinstance(c["pass"], bool)
        assert c["status"] == ("pass" if c["pass"] else "fail")
        assert c.get("kind", "ratio") in KINDS  # how the report shows it (dsa_mj.units)
    assert list((out / name / "figures").glob("*.png"))


@pytest.mark.parametrize("name", SUITE.names())
def test_without_figures_every_result_is_the_same_and_no_figure_is_drawn(smoke, tmp_path, name):
    """``RunOptions(figures=False)`` (a sweep's tasks): no figures/ folder, and result.json the same
    bit for bit as the run that drew them, but for its wall time (a study, fastest_move, times its
    search and checks that time: there only the figures)."""
    out, _ = smoke(name)
    plain = execute_experiment(name, _options(tmp_path, figures=False)).result
    assert (out / name / "figures").is_dir() and not (tmp_path / name / "figures").exists()
    assert plain["status"] == "complete"
    if SUITE[name].study:
        return
    drawn = json.loads((out / name / "result.json").read_text())
    assert json.loads((tmp_path / name / "result.json").read_text()) == plain
    for result in (plain, drawn):
        assert result.pop("wall_time_s") > 0
    assert json.dumps(plain, sort_keys=True) == json.dumps(drawn, sort_keys=True)


@pytest.mark.parametrize("name", SUITE.names())
def test_every_check_names_a_report_row_its_experiment_declares(smoke, name):
    _, run = smoke(name)
    declared = SUITE[name].row_ids
    assert len(run.rows) == len(run.result["checks"])
    assert tuple(c["row"] for c in run.result["checks"]) == run.rows  # result.json carries them
    if declared:
        unknown = {r for r in run.rows if r not in declared}
        assert not unknown, f"{name}: checks name undeclared rows {unknown}"
        assert set(run.rows) == set(declared), f"{name}: rows fed by no check {set(declared) - set(run.rows)}"
    else:  # an experiment outside docs/design.md §6's table: its checks are in result.json only
        assert all(r is None for r in run.rows)


@pytest.mark.parametrize("name", SUITE.names())
def test_every_series_panel_of_the_recording_names_its_unit_and_shows_one(smoke, name):
    """Each bar-chart view (FRFs, PSDs, histograms) names its unit in brackets, the series it
    shows are in that unit and no other, and every series recorded has a view (the blueprint is read
    from the .rrd)."""
    out, _ = smoke(name)
    assert_series_views_name_their_units(out / name / "recording.rrd")


def recording(smoke, name: str) -> tuple[dict[str, np.ndarray], dict]:
    """The smoke run's recording read back (SI) and its result's sim."""
    out, run = smoke(name)
    return read_recording(out / name / "recording.rrd"), run.result["sim"]


def test_the_recorded_frequency_responses_read_back_as_measured(smoke):
    """Magnitudes are recorded in dB re 1 m/V, read back in m/V: the largest |u_f -> x_c| below 2 kHz
    is result.json's, to the rounding of the dB round trip; the phase shares the grid (Hz)."""
    rec, sim = recording(smoke, "frequency_response")
    f, mag = rec["series/frf_uf_xc_magnitude/x"], rec["series/frf_uf_xc_magnitude/measured"]
    assert_db_si(np.max(mag[f < 2000]), sim["max_u_f_to_x_c_m_per_V"])
    assert 5.0 <= f[0] < 20.0 and 9000.0 < f[-1] <= 9500.0  # the fine sweep's band, Hz
    for io in ("uf_xf", "uf_xc", "uc_xf", "uc_xc"):
        np.testing.assert_array_equal(rec[f"series/frf_{io}_phase/x"], rec[f"series/frf_{io}_magnitude/x"])


def test_the_recorded_sensitivity_reads_back_as_measured(smoke):
    rec, sim = recording(smoke, "fine_loop")
    np.testing.assert_array_equal(rec["series/sensitivity_measured/x"], sim["measured_lines_hz"])
    assert_db_si(rec["series/sensitivity_measured/measured"],
                 10.0 ** (np.array(sim["measured_sensitivity_db"]) / 20))


def test_the_recorded_sliding_response_crosses_0_db_where_the_experiment_found(smoke):
    rec, sim = recording(smoke, "sliding_mode")
    f, T = rec["series/sliding_response_magnitude/x"], rec["series/sliding_response_magnitude/leadlag_T"]
    i = int(np.argmax(T))
    assert f[i + np.flatnonzero(T[i:] < 1.0)[0]] == sim["leadlag_unity_gain_hz"]


def test_the_recorded_psd_and_histogram_are_in_hz_and_newtons(smoke):
    rec, sim = recording(smoke, "floor_disturbance")
    f, P = rec["series/psd/x"], rec["series/psd/x_f"]
    assert f[np.argmax(P)] == sim["peak_hz"]
    rec, sim = recording(smoke, "friction")
    centres, counts = rec["series/breakaway/x"], rec["series/breakaway/count"]
    assert counts.sum() == sim["n"]
    filled = centres[counts > 0]  # 2.5 N bins: the extreme forces lie in the outer filled ones
    assert filled[0] - 1.25 <= sim["min_N"] < filled[0] + 1.25
    assert filled[-1] - 1.25 <= sim["max_N"] < filled[-1] + 1.25
    assert rec["series/breakaway_map/measured"].max() == sim["max_N"]
    x_c = rec["series/breakaway_map/x"]  # m (shown in mm): the map's first knot, then along the rail
    assert_si(x_c[0], RIG.friction.rail_min_m)
    assert np.all(np.diff(x_c) > 0) and x_c[-1] < RIG.friction.rail_max_m


# -- what each one measures -------------------------------------------------------------------------

def test_frequency_response_identifies_table1(smoke):
    sim = smoke("frequency_response")[1].result["sim"]
    fit = sim["fit"]
    # even the short smoke measurement identifies the rig's Table 1 values to 10 %
    assert fit["k_N_per_m"] == pytest.approx(RIG.fine.k_N_per_m, rel=0.1)
    assert fit["K_af_N_per_V"] == pytest.approx(RIG.fine.K_af_N_per_V, rel=0.1)
    assert fit["K_ac_N_per_V"] == pytest.approx(RIG.coarse.K_ac_N_per_V, rel=0.1)
    assert 200.0 < sim["coarse_mode_hz"] < 280.0


def test_floor_disturbance_is_tens_of_nanometres_below_80_hz(smoke):
    sim = smoke("floor_disturbance")[1].result["sim"]
    assert 20e-9 < sim["x_f_half_range_m"] < 300e-9
    assert sim["power_fraction_below_80hz"] > 0.9


def test_friction_push_tests_read_the_map(smoke):
    sim = smoke("friction")[1].result["sim"]
    assert sim["n"] == 20
    lo, hi = RIG.friction.min_N, RIG.friction.max_N
    assert lo * 0.99 <= sim["min_N"] <= sim["mean_N"] <= sim["max_N"] <= hi * 1.05
    assert sim["gauge_error_vs_map_max_rel"] < 0.05


def test_friction_histogram_holds_every_force():
    """Fig. 6's bins (5-42.5 N) for the paper's range; a rig with stronger (or weaker) bearings
    gets bins that hold all of its forces (they were dropped from the histogram before)."""
    from experiments.friction import FIG6_BINS_N, histogram_bins

    assert histogram_bins(np.array([7.7, 19.0, 40.2])) is FIG6_BINS_N
    for forces in ([73.8, 149.0, 224.0], [0.5, 3.0], [7.7, 42.5]):
        bins = histogram_bins(np.array(forces))
        counts, _ = np.histogram(forces, bins=bins)
        assert counts.sum() == len(forces) and len(bins) <= len(FIG6_BINS_N) + 1
        assert np.allclose(np.diff(bins), bins[1] - bins[0]) and (bins[1] - bins[0]) % 2.5 == 0


def test_control_comparison_tracks_the_start_of_tr3(smoke):
    sim = smoke("control_comparison")[1].result["sim"]
    for name in SUITE["control_comparison"].runs:
        s = sim[name]
        assert s["stop"] == StopReason.COMPLETED.value
        # the first 0.2 s of a slow move: nanometre errors, the carriage follows within the stroke
        assert 0 < s["max_abs_error_m"] < 1e-6
        assert 0 < s["max_abs_rel_m"] < RIG.fine.stroke_m
    ratio = sim["smc"]["max_abs_rel_m"] / sim["leadlag"]["max_abs_rel_m"]
    assert sim["rel_reduction"] == pytest.approx(1 - ratio)


def test_fast_positioning_reports_table2_keys(smoke):
    run = smoke("fast_positioning")[1]
    sim = run.result["sim"]
    for name in SUITE["fast_positioning"].runs:
        s = sim[name]
        assert set(TABLE2_KEYS) <= set(s)
        assert s["stop"] == StopReason.COMPLETED.value and s["end_stop"] is False
        for key in ("settling_30nm_s", "settling_10nm_s"):
            assert s[key] is None  # the smoke record ends before arrival: nan in JSON
        traj = fp.TRAJECTORIES[name](t0_s=sim["t0_s"])
        # the record (0.3 s, move from 0.05 s) covers Tr1's acceleration and most of Tr2's
        assert 0.5 * traj.v_max_m_per_s < s["max_speed_m_per_s"] < RIG.sensor.v_max_m_per_s
        assert 0 < s["max_force_N"] <= RIG.coarse.F_max_N
        assert 0 < s["max_abs_rel_m"] < RIG.fine.stroke_m
        assert 0 < s["max_abs_error_motion_m"] < 1e-6
        assert 0 <= s["static_pp_m"] < 20e-9  # before the move: the loop at rest
        assert 0 <= s["kf_error_static_m"] < 1e-6
        assert math.isfinite(s["kf_error_motion_m"])
    assert {"table2", "static_precision"} <= set(run.rows)


# -- the run layer ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", DYNAMIC)
def test_recordings_tick_at_the_rigs_sampling_rate(tmp_path, name):
    # half the rig's 20 kHz: a recording timed at models/dsa.xml's rate would be off by a factor 2
    fs = 10_000
    assert fs != RIG.fs_hz
    config = tmp_path / "fs.toml"
    config.write_text(f"fs_hz = {float(fs)!r}\n")
    run_experiment(name, RunOptions(seed=0, smoke=True, out=tmp_path, rerun="save", quiet=True,
                                    config=config))
    rec = read_recording(tmp_path / name / "recording.rrd")
    for run in SUITE[name].runs:
        tick = rec[f"{run}/tick"]
        assert tick.size > 1000 and np.array_equal(tick, np.arange(tick.size))
        np.testing.assert_array_equal(rec[f"{run}/sim_time_ns"], tick * (10**9 // fs))


def test_a_design_config_equal_to_the_rigs_changes_nothing(smoke, tmp_path):
    name = "control_comparison"
    config = tmp_path / "design.toml"
    config.write_text(RIG.to_toml())
    run = execute_experiment(name, _options(tmp_path, design_config=config))
    nominal = smoke(name)[1]
    assert run.result["design"] == str(config)
    assert run.result["sim"] == nominal.result["sim"]  # bit for bit
    assert run.result["checks"] == nominal.result["checks"]


def test_a_design_config_changes_the_controllers_not_the_plant(smoke, tmp_path):
    name = "fast_positioning"
    mismatch = 1.15  # the suspension stiffness k taken 15 % too stiff in the design
    config = tmp_path / "design.toml"
    config.write_text(f"[fine]\nk_N_per_m = {RIG.fine.k_N_per_m * mismatch!r}\n")
    run = execute_experiment(name, _options(tmp_path, design_config=config))
    sim, nominal = run.result["sim"], smoke(name)[1].result["sim"]
    assert run.result["design"] == str(config)
    # the plant: the same seeded rig, so its record with both actuators off is the same, bit for bit
    assert sim["open_loop_half_range_m"] == nominal["open_loop_half_range_m"]
    # the controllers: the Kalman filter reads the true spring force as carriage motion, an error
    # e_c = (k_true / k - 1)(x_f - x_c) (README, Reproduction), several times the matched design's
    for tr in SUITE[name].runs:
        predicted = abs(1 / mismatch - 1) * sim[tr]["max_abs_rel_m"]
        assert 0.5 * predicted < sim[tr]["kf_error_motion_m"] < 2 * predicted
        assert sim[tr]["kf_error_motion_m"] > 3 * nominal[tr]["kf_error_motion_m"]


def test_unknown_experiment_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="unknown experiment 'nope'"):
        run_experiment("nope", RunOptions(out=tmp_path, quiet=True))


@pytest.mark.parametrize("option", ["config", "design_config"])
def test_bad_config_is_a_clear_error(tmp_path, option):
    bad = tmp_path / "bad.toml"
    bad.write_text("[frame]\nm_kg = -1\n")
    with pytest.raises(ConfigError, match=r"frame\.m_kg"):
        run_experiment("friction", RunOptions(out=tmp_path, quiet=True, smoke=True, **{option: bad}))
