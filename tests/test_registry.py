"""The experiment registry: one declaration per experiment module, everything else derived from it,
and cheap enough that the CLI lists the experiments without loading MuJoCo."""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

import experiments
from dsa_mj.cli import main as cli
from experiments.registry import SUITE, Claim, DeclarationError, Experiment, Row, Suite

#: the paper's order (Fig. 4 to Fig. 16), then the study: reproduce's report and run order are public
PAPER_ORDER = ("frequency_response", "floor_disturbance", "friction", "fine_loop", "sliding_mode",
               "control_comparison", "fast_positioning", "fastest_move", "learn", "repeat")
HEAVY = ("mujoco", "numpy", "scipy", "matplotlib", "control", "rerun", "numba")
#: a declaration at the start of a line, read as text (not as the registry reads it)
DECLARES = re.compile(r"^EXPERIMENT\s*=", re.MULTILINE)


def test_every_module_that_declares_an_experiment_is_listed_under_its_own_name_in_the_papers_order():
    here = Path(experiments.__file__).parent  # a module experiments/NAME.py or a package experiments/NAME/
    sources = {p.stem: p for p in here.glob("*.py")} | {p.parent.name: p for p in here.glob("*/__init__.py")}
    declaring = {name for name, p in sources.items() if DECLARES.search(p.read_text())}
    assert SUITE.names() == PAPER_ORDER and set(PAPER_ORDER) == declaring
    for name in SUITE.names():
        declared = SUITE[name]
        assert declared.name == name and declared.module == f"experiments.{name}"
        assert declared.paper and declared.description
        assert sys.modules[declared.module].EXPERIMENT is declared


def _package(root: Path, files: dict[str, str]) -> str:
    """A package ``pkg_<root's name>`` under ``root`` with ``files`` ({relative path: source})."""
    name = f"pkg_{root.name}"
    for rel, text in {"__init__.py": "", **files}.items():
        (root / name / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / name / rel).write_text(text)
    return name


DECLARE = "from experiments.registry import Experiment, Row\nEXPERIMENT = Experiment({})\n"


def test_the_listing_reads_the_sources_and_orders_by_first_figure_then_studies(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    package = _package(tmp_path, {
        "late.py": DECLARE.format('paper="Figs. 12, 3", description="12 first"'),
        "early.py": "raise RuntimeError('ran')\n" + DECLARE.format('paper="Fig. 3", description=""'),
        "also_early.py": DECLARE.format('paper="Table 1, Fig. 3", description="3, tie: by name"'),
        "tables.py": DECLARE.format('paper="Table 2", description="no figure: after those with one"'),
        "aside/__init__.py": DECLARE.format('paper="Fig. 1", description="a study", study=True'),
        "helper.py": "EXPERIMENTS = 3\ndef f():\n    EXPERIMENT = Experiment(paper='Fig. 1')\n",
        "notes.py": '"""EXPERIMENT = Experiment(paper="Fig. 1") in a docstring"""\n',
    })
    suite = Suite(package)
    assert suite.names() == ("also_early", "early", "late", "tables", "aside")
    assert "helper" not in suite and not any(m.startswith(package + ".") for m in sys.modules)
    with pytest.raises(RuntimeError, match="ran"):
        suite["early"]  # loading imports the module; listing did not
    declared = suite["aside"]
    assert (declared.name, declared.module, declared.study) == ("aside", f"{package}.aside", True)
    assert sys.modules[f"{package}.aside"].EXPERIMENT is declared
    with pytest.raises(KeyError):
        suite["helper"]


@pytest.mark.parametrize(("declaration", "message"), [
    ('paper=PAPER, description=""', "bad.py:2: EXPERIMENT's paper= must be a literal str"),
    ('paper="Fig. 2", description="", study=STUDY', "bad.py:2: EXPERIMENT's study= must be a literal bool"),
    ('name="bad", paper="Fig. 2", description=""', "bad.py:2: drop name=: an experiment is named after"),
    ('description="no paper"', "bad.py:2: EXPERIMENT has no paper= (required)"),
    ('"Fig. 2", "positional"', "bad.py:2: give Experiment's fields by keyword"),
    ('**FIELDS', "bad.py:2: give Experiment's fields by keyword"),
])
def test_a_declaration_the_listing_cannot_read_is_one_line_naming_its_file_and_line(tmp_path, monkeypatch,
                                                                                     declaration, message):
    monkeypatch.syspath_prepend(str(tmp_path))
    package = _package(tmp_path, {"bad.py": DECLARE.format(declaration)})
    with pytest.raises(DeclarationError) as raised:
        Suite(package).names()
    assert str(raised.value).startswith(f"{package}/{message}") and "\n" not in str(raised.value)


@pytest.mark.parametrize(("source", "message"), [
    ("EXPERIMENT = SUITE.add(Experiment(paper='Fig. 2', description=''))\n",
     "bad.py:1: declare it as EXPERIMENT = Experiment(paper=..., ...)"),
    (DECLARE.format('paper="Fig. 2", description=""') * 2, "bad.py:2: EXPERIMENT is assigned 2 times"),
    ("EXPERIMENT = Experiment(paper='Fig. 2',\n", "bad.py:1: '(' was never closed"),
])
def test_a_module_that_declares_badly_is_refused_in_one_line(tmp_path, monkeypatch, source, message):
    monkeypatch.syspath_prepend(str(tmp_path))
    package = _package(tmp_path, {"bad.py": source})
    with pytest.raises(DeclarationError, match=re.escape(f"{package}/{message}")):
        Suite(package).names()


def test_an_experiment_module_is_named_in_lower_case(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    package = _package(tmp_path, {"Bad.py": DECLARE.format('paper="Fig. 2", description=""')})
    with pytest.raises(DeclarationError, match=f"{package}/Bad.py: experiment name 'Bad' must be a lower"):
        Suite(package).names()


def test_a_malformed_declaration_names_its_module_when_loaded(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    twice = DECLARE.format('paper="Fig. 2", description="", runs=("a", "a")')
    suite = Suite(_package(tmp_path, {"bad.py": twice}))
    assert suite.names() == ("bad",)  # what listing reads is fine
    with pytest.raises(DeclarationError, match=rf"^{suite.package}\.bad: runs \('a', 'a'\) repeat a name$"):
        suite["bad"]


@pytest.mark.parametrize("bad", [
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
        Experiment(**{"paper": "", "description": "", **bad})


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


def _command(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name", ["friction", "fastest_move"])  # a module; a package (no __main__.py)
def test_python_m_experiment_is_dsa_mj_run(name):
    """experiments/__init__.py dispatches ``python -m experiments.NAME`` to the command of ``dsa-mj run
    NAME``: the same options, the same one-line error and exit code for a bad one."""
    run = _command("-m", "dsa_mj.cli", "run", name, "--help")
    module = _command("-m", f"experiments.{name}", "--help")
    assert module.returncode == run.returncode == 0, module.stderr
    assert module.stdout.startswith(f"usage: python -m experiments.{name} [-h] [--seed SEED]")
    assert module.stdout.partition("\noptions:\n")[2] == run.stdout.partition("\noptions:\n")[2] != ""
    run, module = (_command(*argv, "--no-such-option") for argv in (["-m", "dsa_mj.cli", "run", name],
                                                                    ["-m", f"experiments.{name}"]))
    assert module.returncode == run.returncode == 2
    assert module.stderr == run.stderr.replace("dsa-mj:", f"python -m experiments.{name}:", 1)
    assert module.stderr.count("\n") == 1 and "unrecognized arguments: --no-such-option" in module.stderr


def test_python_m_a_module_that_is_not_an_experiment_is_left_to_python():
    p = _command("-m", "experiments.on_rig", "--help")  # run as a script: it defines things, prints nothing
    assert (p.returncode, p.stdout, p.stderr) == (0, "", "")


@pytest.mark.parametrize(("orig_argv", "argv", "located"), [
    (["python", "-m", "experiments.friction", "--smoke"], ["-m", "--smoke"], "experiments.friction"),
    (["python", "-X", "dev", "-mexperiments.friction"], ["-m"], "experiments.friction"),
    (["python", "-Bm", "experiments.friction", "-m"], ["-m", "-m"], "experiments.friction"),
    (["python", "-BmX", "--smoke"], ["-m", "--smoke"], "X"),
    (["python", "run.py", "-m"], ["run.py", "-m"], None),  # a script, its argument "-m" first
    (["python", "-c", "..."], ["-c"], None),
])
def test_the_module_python_m_locates_is_read_from_the_command_line(monkeypatch, orig_argv, argv, located):
    monkeypatch.setattr(sys, "orig_argv", orig_argv)
    monkeypatch.setattr(sys, "argv", argv)
    assert experiments.module_being_located() == located
