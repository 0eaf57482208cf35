"""Config cross-checks at load: values each in range that contradict each other
are refused with one line naming the keys and values; the provenance a result records.

Each test says what the same input did before the checks existed."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsa_mj.cli import main as cli
from dsa_mj.params import (
    EULER_STABILITY_LIMIT,
    MODEL_PATH,
    ConfigError,
    InconsistentConfig,
    RigParams,
    fastest_mode,
    load_rig_config,
)
from dsa_mj.sim.disturbance import FloorVibration
from dsa_mj.sim.friction import beta_law

RIG = RigParams.default()


def _toml(tmp_path, text: str):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def _refused(tmp_path, text: str, *needles: str) -> str:
    with pytest.raises(ConfigError) as e:
        RigParams.from_toml(_toml(tmp_path, text))
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path) in msg
    for needle in needles:
        assert needle in msg, msg
    return msg


# -- friction --------------------------------------------------------------------------------
def test_friction_min_above_max_is_refused(tmp_path):
    """Before: min_N = 40.2 > max_N = 7.7 (mean 19 between them) was accepted; the Beta law got a
    negative scale, every knot of the friction map was NaN and `dsa-mj run fast_positioning` exited
    0 with its checks passing."""
    _refused(tmp_path, "[friction]\nmin_N = 40.2\nmax_N = 7.7\n", "min_N = 40.2", "mean_N = 19",
             "max_N = 7.7")


def test_friction_all_zero_is_refused(tmp_path):
    """Before: accepted; the plant's construction raised ZeroDivisionError (width 0)."""
    _refused(tmp_path, "[friction]\nmin_N = 0\nmax_N = 0\nmean_N = 0\nstd_N = 0\n", "min_N < mean_N < max_N")


def test_friction_std_beyond_the_beta_bound_is_refused(tmp_path):
    """Before: accepted; the plant's construction raised a ValueError traceback (friction.py)."""
    msg = _refused(tmp_path, "[friction]\nstd_N = 20.0\n", "std_N = 20", "15.48")
    bound = math.sqrt((19.0 - 7.7) * (40.2 - 19.0))
    assert f"{bound:.4g}" in msg


stat = st.floats(0.0, 100.0)


@settings(max_examples=300, deadline=None)
@given(stat, stat, stat, stat)
def test_friction_statistics_are_accepted_exactly_when_a_law_has_them(lo, mean, hi, std):
    """Accepted: the Beta law friction.py builds has exactly the requested mean and std, and
    finite quantiles from min_N to max_N at 200 knots. Refused: no law on [min, max] has them
    (min < mean < max fails, or std^2 >= (mean - min)(max - mean), beyond the Bhatia-Davis bound
    on any law's variance, or std = 0) or std is below 1e-6 of the width (a numerically
    degenerate law). Before: every combination in range was accepted, realisable or not."""
    changes = {"friction": {"min_N": lo, "mean_N": mean, "max_N": hi, "std_N": std}}
    try:
        rig = RIG.updated(changes)
    except InconsistentConfig as e:
        assert "friction" in str(e) and "\n" not in str(e)
        impossible = not (lo < mean < hi) or not 0 < std**2 < (mean - lo) * (hi - mean)
        assert impossible or std < 1e-6 * (hi - lo) or (std**2 - (mean - lo) * (hi - mean)) > -1e-12 * hi**2
        return
    law = beta_law(rig.friction)
    assert law.mean() == pytest.approx(mean, rel=1e-9, abs=1e-12)
    assert law.std() == pytest.approx(std, rel=1e-6, abs=1e-12)
    q = law.ppf(np.linspace(0.0, 1.0, 200))
    assert np.all(np.isfinite(q)) and q[0] == pytest.approx(lo) and q[-1] == pytest.approx(hi)


def test_reversed_rail_is_refused_at_load(tmp_path):
    """Before: accepted at load; the plant's construction raised a ValueError traceback later."""
    _refused(tmp_path, "[friction]\nrail_min_m = 0.11\nrail_max_m = -0.01\n", "rail_min_m = 0.11",
             "rail_max_m = -0.01")


def test_friction_the_motor_cannot_overcome_is_refused(tmp_path):
    """Before: accepted; K_ac = 1 N/V gives a 10 N motor against up to 40.2 N of breakaway
    friction: a carriage that cannot move on parts of the rail, reported only as failed checks."""
    _refused(tmp_path, "[coarse]\nK_ac_N_per_V = 1.0\n", "max_N = 40.2", "K_ac_N_per_V", "10 N")


# -- actuators, floor, integration step -----------------------------------------------------------
def test_dac_range_below_the_amplifier_limit_is_refused(tmp_path):
    """Before: accepted; the DAC clipped at 1 V while the supervisor clamped and the loop watched
    saturation at 10 V and 4.9 V, limits the command could never reach."""
    _refused(tmp_path, "[dac]\nrange_V = 1.0\n", "fine.u_max_V = 10", "dac.range_V = 1")


def test_floor_highpass_above_the_mode_is_refused(tmp_path):
    """Before: accepted; the floor's spectrum then peaked at the high-pass, not at its mode."""
    _refused(tmp_path, "[floor]\nhighpass_hz = 50.0\n", "highpass_hz = 50", "mode_hz = 20")


def test_fastest_mode_is_the_second_fine_mode_of_the_defaults():
    """Closed forms: the ~6 kHz mode sqrt(k_flex (1/m_lens + 1/m_app)) / 2 pi dominates the defaults;
    a stiff frame on its own (rolling elements sliding: nothing else rides rigidly on it)."""
    f, keys = fastest_mode(RIG)
    assert f == pytest.approx(RIG.fine.mode2_hz, rel=1e-5) and "k_flex" in keys
    stiff_frame = RIG.updated({"frame": {"k_N_per_m": 1e11, "m_kg": 1.0}, "substeps": 10})
    f, keys = fastest_mode(stiff_frame)
    assert keys.startswith("frame.") and f == pytest.approx(math.sqrt(1e11 / 1.0) / (2 * math.pi), rel=1e-3)


def test_a_mode_the_physics_step_cannot_integrate_is_refused_and_the_suggestion_works(tmp_path):
    """Before: accepted; MuJoCo raised mjWARN_BADQACC at the first ticks and silently reset the
    state (x_f back to 0), so a run went on with nonsense. The refusal names the substeps that
    would integrate it, and that many do (no MuJoCo warning over 50 ms of a swinging command)."""
    msg = _refused(tmp_path, "[fine]\nk_flex_N_per_m = 3e6\n", "fs_hz = 20000", "substeps = 2",
                   "fine.k_flex_N_per_m")
    need = int(msg.rsplit("substeps >= ", 1)[1].split()[0])
    rig = RIG.updated({"fine": {"k_flex_N_per_m": 3e6}, "substeps": need})
    assert 2 * math.pi * fastest_mode(rig)[0] * rig.timestep_s < EULER_STABILITY_LIMIT
    with pytest.raises(InconsistentConfig):
        RIG.updated({"fine": {"k_flex_N_per_m": 3e6}, "substeps": need - 1})
    from dsa_mj.sim.plant import Plant

    p = Plant(rig, seed=0)
    for n in range(1000):
        p.step(0.5 * math.sin(n / 3), 0.0)
    assert p.warnings() == {} and math.isfinite(p.truth.x_f)


def test_a_numerically_unstable_floor_filter_is_refused():
    """Before: at fs = 1 MHz the floor filter's transfer-function coefficients put a pole outside
    the unit circle: the floor moved by 1e103 m and MuJoCo reset the state from the first tick."""
    rig = RIG.updated({"fs_hz": 1e6, "substeps": 1, "delay_ticks": 0.0})
    with pytest.raises(ConfigError, match=r"floor\.mode_hz = 20 Hz.*fs_hz = 1e\+06 Hz"):
        FloorVibration(rig.floor, rig.fs_hz, np.random.default_rng(0), 20000)
    x, _ = FloorVibration(RIG.floor, RIG.fs_hz, np.random.default_rng(0), 20000).block()  # the default
    assert np.sqrt(np.mean(x**2)) < 3 * RIG.floor.rms_m


# -- the file itself -------------------------------------------------------------------------------
def test_a_rig_table_beside_other_tables_is_refused(tmp_path):
    """Before: `data.get("rig", data)` silently ignored [frame] next to [rig]."""
    _refused(tmp_path, "[rig.fine]\nk_N_per_m = 40.0\n[frame]\nm_kg = 50.0\n", "[rig]", "frame")
    only = RigParams.from_toml(_toml(tmp_path, "[rig.frame]\nm_kg = 50.0\n"))
    assert only.frame.m_kg == 50.0  # a [rig] table alone still works


def test_a_rig_key_that_is_not_a_table_is_refused(tmp_path):
    """Before: `rig = 3` raised AttributeError ('int' object has no attribute 'items')."""
    _refused(tmp_path, "rig = 3\n", "must be a table")


def test_binary_and_folder_configs_are_one_line_errors(tmp_path):
    """Before: a binary file raised UnicodeDecodeError and a folder IsADirectoryError, both as
    tracebacks (the CLI caught only ConfigError and FileNotFoundError)."""
    binary = tmp_path / "model.bin"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match="not a text"):
        RigParams.from_toml(binary)
    with pytest.raises(ConfigError, match="is a folder"):
        RigParams.from_toml(tmp_path)


@pytest.mark.parametrize(("text", "needle"), [
    ("[friction]\nmin_N = 40.2\nmax_N = 7.7\n", "min_N"),
    ("[friction]\nrail_min_m = 0.11\nrail_max_m = -0.01\n", "rail_min_m"),
    ("[rig.fine]\nk_N_per_m = 40.0\n[frame]\nm_kg = 50.0\n", "[rig]"),
    (None, "not a text"),
])
def test_the_cli_reports_a_bad_config_in_one_line_with_exit_2(tmp_path, capsys, text, needle):
    """Before: exit 0 with a NaN friction map, a ValueError / UnicodeDecodeError traceback, or the
    [frame] table ignored."""
    path = tmp_path / "rig.toml"
    if text is None:
        path.write_bytes(b"\xff\xfe\x00binary")
    else:
        path.write_text(text)
    try:  # the file's form is refused by argparse (SystemExit), its content when loaded
        code = cli.main(["run", "friction", "--smoke", "--quiet", "--rerun", "off",
                         "--out", str(tmp_path / "o"), "--config", str(path)])
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "o" / "friction" / "result.json").exists()


# -- provenance --------------------------------------------------------------------------------------
def test_provenance_records_path_hash_and_every_parameter(tmp_path):
    """Before: no function gave a run's parameter provenance (result.json had none)."""
    path = _toml(tmp_path, "[frame]\nm_kg = 50.0\n")
    cfg = load_rig_config(path)
    prov = cfg.provenance()
    assert prov["config_path"] == str(path.resolve())
    assert prov["config_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert prov["model_sha256"] == hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()
    assert RIG.updated(prov["rig"]) == cfg.params and cfg.params.frame.m_kg == 50.0  # complete
    default = load_rig_config(None).provenance()
    assert default["config_path"] is None and default["config_sha256"] is None
    assert RIG.updated(default["rig"]) == RIG
    from dsa_mj.design.params import DesignParams

    assert load_rig_config(None).provenance(DesignParams())["design"]["alpha"] == DesignParams().alpha
