"""The experiments: a module ``experiments/NAME.py`` (or a package ``experiments/NAME/``) per paper
figure or study, each declaring ``EXPERIMENT = Experiment(...)`` and found by experiments/registry.py;
beside them the run layer (common.py: options, context, checks; run.py: run folder and result.json; rigs.py:
the rig a run drives; user_controller.py: your controller, ``--controller``), the figures' axes
(plotting.py), the lab-rig helpers (on_rig.py).

``python -m experiments.NAME [OPTIONS]`` is ``dsa-mj run NAME [OPTIONS]``: the same options, exit codes
and one-line errors. It is dispatched here, the one place for every experiment, because this is the one
file Python runs first: ``-m`` imports a module's package before it locates the module, so this
package's import sees every ``python -m experiments.NAME`` before any of the experiment's own imports
(matplotlib, MuJoCo, the controllers: seconds). The command starts here
(``dsa_mj.cli.main.run_module``), so dsa-mj run's guard (Ctrl-C, SIGTERM, one-line errors) holds from
the experiment's first import on; it imports the experiment as ``experiments.NAME`` itself, and the
interpreter exits with the command's code before runpy would run the module's body as ``__main__``. So
no experiment module carries an entry preamble of its own, and no experiment package a ``__main__.py``.
Any other module run with ``-m`` (one that declares no experiment: ``python -m experiments.on_rig``, a
module of an experiment package) is left to Python.
"""

from __future__ import annotations

import sys


def module_being_located() -> str | None:
    """The module ``python -m MODULE`` is locating now (importing its packages), or None.

    While it does, ``sys.argv`` is ``["-m", *ARGS]`` (the Python documentation of ``-m``) and
    ``sys.orig_argv`` ends with ``MODULE, *ARGS``, or ``-mMODULE, *ARGS`` (flags before ``m``
    in one word, e.g. ``-Bm``, take no value)."""
    argv, orig = sys.argv, sys.orig_argv
    if not argv or argv[0] != "-m" or len(orig) <= len(argv):
        return None
    word = orig[-len(argv)]
    return word.split("m", 1)[1] if word.startswith("-") else word


def run_experiment_command() -> None:
    """If the interpreter was started as ``python -m experiments.NAME`` for an experiment NAME: run
    ``dsa-mj run NAME`` with its arguments and exit with its code (never returns then)."""
    module = module_being_located()
    package, _, name = (module or "").partition(".")
    if package != __name__ or not name.isidentifier():
        return
    from experiments.registry import SUITE  # light: the experiments are listed from their sources

    if name in SUITE:
        from dsa_mj.cli.main import run_module  # the one arrow up a floor: an entry point, held in tests

        sys.exit(run_module(name, sys.argv[1:]))


run_experiment_command()
