"""Which exceptions are the user's to fix, and their one line (exit code 2, no traceback).

A bad ``--config`` (:class:`dsa_mj.params.ConfigError`, also for parameters the controllers
cannot be designed from), a rig nobody serves (:class:`hw.safety.RigFault` before a run starts),
a run folder in use or one that cannot be made (:class:`dsa_mj.runtime.runfolder.RunFolderError`), a
missing or damaged recording (``FileNotFoundError``, :class:`dsa_mj.record.reader.DamagedRecording`),
an export that cannot be written (:class:`dsa_mj.record.reader.ExportError`),
a dask scheduler that cannot be reached (:class:`dsa_mj.sweep.cluster.EngineError`), a web viewer that
cannot start (:class:`dsa_mj.record.web.WebViewerError`: a port in use, a bad ``--host``),
a ``--controller`` that cannot run (:class:`experiments.user_controller.ControllerError`),
and an experiment that refuses an option (``SystemExit`` with a message) are the user's; anything
else is a bug and keeps its traceback.

The classes are looked up in the modules already loaded (an exception of a class whose module
is not loaded cannot have been raised), so that ``dsa-mj --help`` stays free of numpy and MuJoCo.
"""

from __future__ import annotations

import sys

#: (module, class) of the exceptions that are user errors
USER_ERRORS = (
    ("builtins", "FileNotFoundError"),
    ("dsa_mj.params", "ConfigError"),
    ("dsa_mj.runtime.runfolder", "RunFolderError"),
    ("dsa_mj.record.reader", "DamagedRecording"),
    ("dsa_mj.record.reader", "ExportError"),
    ("hw.safety", "RigFault"),
    ("dsa_mj.sweep.cluster", "EngineError"),
    ("dsa_mj.record.web", "WebViewerError"),
    ("experiments.user_controller", "ControllerError"),
)


def is_user_error(error: BaseException) -> bool:
    """Is ``error`` one of :data:`USER_ERRORS`?"""
    for module, name in USER_ERRORS:
        cls = getattr(sys.modules.get(module), name, None)
        if isinstance(cls, type) and isinstance(error, cls):
            return True
    return False


def one_line(error: BaseException | str) -> str:
    """The first line of the error's message (its type's name if it has none); an OSError with a
    file as ``FILE: reason`` ("runs/x/result.json: No such file or directory"), not Python's raw
    "[Errno 2] ..." form."""
    if isinstance(error, OSError) and error.strerror and error.filename is not None:
        text = f"{error.filename}: {error.strerror}"
        if error.filename2 is not None:
            text = f"{error.filename} -> {error.filename2}: {error.strerror}"
        return text.splitlines()[0]
    text = str(error).strip()
    if not text and isinstance(error, BaseException):
        text = type(error).__name__
    return text.splitlines()[0] if text else "error"


def report(prog: str, error: BaseException | str) -> int:
    """Print ``PROG: MESSAGE`` as one line on stderr; the exit code of a user error, 2."""
    print(f"{prog}: {one_line(error)}", file=sys.stderr, flush=True)
    return 2


def guarded(prog: str, main, *args):
    """``main(*args)``, with every user error (and a ``SystemExit`` carrying a message) turned
    into one line on stderr and exit code 2; other exceptions propagate."""
    try:
        return main(*args)
    except SystemExit as e:
        if isinstance(e.code, str):  # raise SystemExit("why"): a refusal, said in one line
            return report(prog, e.code)
        raise
    except Exception as e:
        if is_user_error(e):
            return report(prog, e)
        raise
