"""How a command-line entry point runs, the same for ``dsa-mj`` and ``python -m experiments.NAME``.

:func:`run_as_command` runs ``main`` with the user errors turned into one line and exit code 2
(:func:`dsa_mj.runtime.usererrors.guarded`), SIGINT / SIGTERM ending the command with one line and 130 /
143 (:func:`dsa_mj.runtime.interrupts.run_command`), and output into a pipe its reader closed (``| head``)
ending quietly with 0. Light to import: nothing heavy is loaded before ``main`` runs under the guard.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any


def run_as_command(prog: str, main: Callable[..., int | None], *args: Any) -> int:
    """``main(*args)`` as the command ``prog`` (named in its one-line messages); its exit code."""
    from dsa_mj.runtime.interrupts import run_command
    from dsa_mj.runtime.usererrors import guarded

    try:
        return run_command(guarded, prog, main, *args, prog=prog)
    except BrokenPipeError:  # output piped into `head` and the like: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 0
