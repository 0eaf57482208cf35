"""Every result.json (and the recording's metadata) records where its parameters came from and
all of them: the config file's path and sha256, every rig parameter, the
design constants, and the config and parameters the controllers were designed from.

Before: result.json held only ``design`` ("rig" or the design config's path); the config file
used, its content and the parameters were not recorded, so two runs with different files of the
same name could not be told apart."""

from __future__ import annotations

import dataclasses
import hashlib
import json

from dsa_mj.design.params import DesignParams
from dsa_mj.params import MODEL_PATH, RigParams
from dsa_mj.record import read_metadata
from experiments.common import RunOptions
from experiments.run import execute_experiment

RIG = RigParams.default()


def test_result_and_recording_record_the_configs_and_every_parameter(tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text("[frame]\nm_kg = 50.0\n")
    design = tmp_path / "design.toml"
    design.write_text("[fine]\nk_N_per_m = 48.3\n")
    options = RunOptions(smoke=True, out=tmp_path / "out", rerun="save", quiet=True, config=config,
                         design_config=design)
    run = execute_experiment("sliding_mode", options)
    prov = run.result["provenance"]
    assert prov["config_path"] == str(config.resolve())
    assert prov["config_sha256"] == hashlib.sha256(config.read_bytes()).hexdigest()
    assert prov["model_path"] == str(MODEL_PATH)
    assert prov["model_sha256"] == hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()
    assert RIG.updated(prov["rig"]) == RIG.updated({"frame": {"m_kg": 50.0}})  # every parameter, as used
    assert prov["design_config_path"] == str(design.resolve())
    assert prov["design_config_sha256"] == hashlib.sha256(design.read_bytes()).hexdigest()
    assert RIG.updated(prov["design_rig"]) == RIG.updated({"fine": {"k_N_per_m": 48.3}})
    assert prov["design"] == json.loads(json.dumps(dataclasses.asdict(DesignParams())))
    on_disk = json.loads((tmp_path / "out" / "sliding_mode" / "result.json").read_text())
    assert on_disk["provenance"] == prov
    meta = read_metadata(tmp_path / "out" / "sliding_mode")["metadata"]
    assert meta["provenance"] == prov


def test_a_run_on_the_defaults_says_so(tmp_path):
    run = execute_experiment("sliding_mode", RunOptions(smoke=True, out=tmp_path, rerun="off", quiet=True))
    prov = run.result["provenance"]
    assert prov["config_path"] is None and prov["config_sha256"] is None
    assert prov["design_config_path"] is None and RIG.updated(prov["rig"]) == RIG
    assert prov["design_rig"] == prov["rig"]
