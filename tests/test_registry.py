"""The experiment registry: one declaration per experiment module, everything else derived from it,
and cheap enough that the CLI lists the experiments without loading MuJoCo."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

import experiments
from dsa_mj.cli import main as cli
from experiments.registry import SUITE, Claim, Experiment, Row, Suite

#: the modules of experiments/ that are not an experiment
INFRASTRUCTURE = {"__init__", "common", "run", "rigs", "plotting", "registry", "report", "reproduce",
                  "on_rig",  # the run layer
                  "calibrate_cmd", "calibrate_report"}  # dsa-mj calibrate: a command, not an experiment
HEAVY = ("mujoco", "numpy", "scipy", "matplotlib", "control", "rerun", "numba")


def test_every_experiment_module_is_registered_under_its_own_name():
    here = Path(experiments.__file__).parent  # a module experiments/NAME.py or a package experiments/NAME/
    modules = {p.stem for p in here.glob("*.py")} | {p.parent.name for p in here.glob("*/__init__.py")}
    modules -= INFRASTRUCTURE
    assert modules == set(SUITE.names())
    for name in SUITE.names():
        declared = SUITE[name]
        assert declared.name == name and declared.module == f"experiments.{name}"
        assert declared.paper and declared.description
        assert sys.modules[declared.module].EXPERIMENT is declared


def test_a_declaration_is_checked_when_it_is_added():
    suite = Suite(("alpha", "beta"))
    first = suite.add(Experiment(name="alpha", paper="Fig. 1", description="one"))
    assert suite.add(Experiment(name="alpha", paper="Fig. 1", description="one")) is first  # re-import
    with pytest.raises(ValueError, match="declared twice, differently"):
        suite.add(Experiment(name="alpha", paper="Fig. 2", description="one"))
    with pytest.raises(ValueError, match="not in the registry's list"):
        suite.add(Experiment(name="gamma", paper="", description=""))
    with pytest.raises(KeyError):
        suite["gamma"]
    assert "beta" in suite and "gamma" not in suite and suite.names() == ("alpha", "beta")


@pytest.mark.parametrize("bad", [
    {"name": "Not-an-id"},
    {"runs": ("smc", "smc")},
    {"runs": ("tr 1",)},
    {"rows": (Row("a", "q", "p"), Row("a", "q2", "p2"))},
    {"blueprint": "fig 4"},
    {"study": True, "dynamic": True},
    {"study": True, "rows": (Row("a", "q", "p"),)},
    {"trajectory_run": "move file"},
    {"runs": ("tr1", "move"), "trajectory_run": "move"},
    {"rows": (Row("a", "q", "p"),), "claims": (Claim("claim", rows=("b",)),)},  # not one of its rows
])
def test_a_malformed_declaration_is_refused(bad):
    with pytest.raises(ValueError):
        Experiment(**{"name": "x", "paper": "", "description": "", **bad})


def test_a_row_id_must_be_an_identifier():
    with pytest.raises(ValueError, match="row id"):
        Row("static precision", "static precision", "+-2.5 nm pp")


def test_the_cli_offers_exactly_the_registered_experiments():
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    assert "{" + ",".join(SUITE.names()) + "}" in out.getvalue()


@pytest.mark.parametrize(("argv", "forbidden"), [
    (["--help"], HEAVY), (["run", "--help"], HEAVY), (["reproduce", "--help"], HEAVY),
    (["design"], ("mujoco", "rerun", "numba")),  # the design needs python-control, not the rig
])
def test_listing_the_experiments_loads_nothing_heavy(argv, forbidden):
    code = ("import contextlib, io, sys\nfrom dsa_mj.cli import main as cli\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    try: cli.main({argv!r})\n    except SystemExit: pass\n"
            f"print(sorted(m for m in {forbidden!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_each_declared_blueprint_is_a_layout_of_the_recorder():
    blueprints = pytest.importorskip("dsa_mj.record.blueprints")  # the layouts' module (record split)
    for e in SUITE:
        if e.blueprint is not None:
            assert callable(getattr(blueprints, e.blueprint, None)), (e.name, e.blueprint)


def test_a_move_file_adds_the_declared_trajectory_run_and_only_there(tmp_path):
    from experiments.common import RunContext, RunOptions
    from experiments.run import run_experiment

    declared = SUITE["fast_positioning"]
    assert declared.trajectory_run is not None
    ctx = RunContext(experiment=declared, options=RunOptions(trajectory=tmp_path / "move.toml"), params=None,
                     design_params=None, folder=tmp_path, figures=tmp_path)
    assert ctx.runs == (*declared.runs, declared.trajectory_run)
    assert RunContext(experiment=declared, options=RunOptions(), params=None, design_params=None,
                      folder=tmp_path, figures=tmp_path).runs == declared.runs
    takers = [e.name for e in SUITE if e.trajectory_run is not None]
    refuses = next(e.name for e in SUITE if e.trajectory_run is None)
    with pytest.raises(SystemExit, match=f"{refuses} takes no move file.*{takers[0]}"):
        run_experiment(refuses, RunOptions(out=tmp_path, trajectory=tmp_path / "move.toml", quiet=True))
    assert not (tmp_path / refuses).exists()  # refused before anything ran


@pytest.mark.parametrize("bad", [
    {},
    {"rows": ("a",), "column": "tr1.x_s", "at_most": 1.0},
    {"column": "tr1.x_s"},
    {"at_most": 1.0},
])
def test_a_claim_selects_rows_or_bounds_one_column(bad):
    with pytest.raises(ValueError, match="either rows or both column and at_most"):
        Claim("claim", **bad)


def test_every_declared_claim_names_its_experiments_rows():
    for experiment in SUITE:
        for claim in experiment.claims:
            assert set(claim.rows) <= set(experiment.row_ids), (experiment.name, claim.label)
    assert [c.rows for c in SUITE["fast_positioning"].claims] == [
        ("static_precision",), (), ("tr12_relative",), ("speed_limit",)]
