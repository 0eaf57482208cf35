"""The rig experiments of the plant issue in smoke mode: they run, write the contract, and the
physics they measure is sane even on a short record."""

from __future__ import annotations

import json

import pytest

from experiments.common import RunOptions, run_experiment


def _run(name: str, tmp_path, seed: int = 0) -> dict:
    out = run_experiment(name, RunOptions(seed=seed, smoke=True, out=tmp_path, rerun="off", quiet=True))
    on_disk = json.loads((tmp_path / name / "result.json").read_text())
    assert on_disk == out
    for key in ("experiment", "seed", "smoke", "versions", "sim", "checks"):
        assert key in out
    assert out["smoke"] is True and out["experiment"] == name
    for c in out["checks"]:
        assert set(c) >= {"name", "paper", "sim", "unit", "tolerance", "pass"}
    assert list((tmp_path / name / "figures").glob("*.png"))
    return out


def test_frequency_response_smoke(tmp_path):
    out = _run("frequency_response", tmp_path)
    fit = out["sim"]["fit"]
    # even the short smoke measurement identifies Table 1 to 10 %
    assert fit["k_N_per_m"] == pytest.approx(42.0, rel=0.1)
    assert fit["K_af_N_per_V"] == pytest.approx(2.59e-2, rel=0.1)
    assert fit["K_ac_N_per_V"] == pytest.approx(51.0, rel=0.1)
    assert 200.0 < out["sim"]["coarse_mode_hz"] < 280.0


def test_floor_disturbance_smoke(tmp_path):
    out = _run("floor_disturbance", tmp_path, seed=3)
    sim = out["sim"]
    assert 20e-9 < sim["x_f_half_range_m"] < 300e-9
    assert sim["power_fraction_below_80hz"] > 0.9


def test_friction_smoke(tmp_path):
    out = _run("friction", tmp_path)
    sim = out["sim"]
    assert sim["n"] == 20
    assert 7.7 * 0.99 <= sim["min_N"] <= sim["mean_N"] <= sim["max_N"] <= 40.2 * 1.05
    assert sim["gauge_error_vs_map_max_rel"] < 0.05


def test_unknown_experiment_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="unknown experiment 'nope'"):
        run_experiment("nope", RunOptions(out=tmp_path, quiet=True))


def test_bad_config_is_a_clear_error(tmp_path):
    from dsa_mj.params import ConfigError

    bad = tmp_path / "bad.toml"
    bad.write_text("[frame]\nm_kg = -1\n")
    with pytest.raises(ConfigError, match=r"frame\.m_kg"):
        run_experiment("friction", RunOptions(out=tmp_path, quiet=True, config=bad, smoke=True))
