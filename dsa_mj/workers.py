"""Worker processes that a command starts (``reproduce``'s process pool): signals from the parent
only, and no worker outliving it.

:func:`worker_init` is the pool's initializer. The worker gets its own process group, so a
Ctrl-C in the terminal reaches the parent only, which forwards the signal once (each run sees
one signal, not two). Between jobs it ignores SIGINT and SIGTERM (a forwarded signal must not
kill an idle worker: the pool would then fail the other worker's job too); a job runs inside
:func:`worker_job` and its own :class:`dsa_mj.interrupts.Interrupts` block, so the signal stops
the job's run cleanly. It forgets the parent's Interrupts block (a forked child inherits it).

If the parent dies (SIGKILL), on Linux the worker gets SIGTERM at once (``PR_SET_PDEATHSIG``): its
run stops and writes its result as interrupted. The worker then exits instead of waiting for
the next job (the pool's pipes never reach end-of-file: the sibling workers hold them open): at
the end of its job, or, idle, within :data:`ORPHAN_POLL_S`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator

from dsa_mj.interrupts import SIGNALS, forget

ORPHAN_POLL_S = 0.25  #: how often an idle worker checks that its parent lives, s

_parent: int | None = None  # the parent's pid, in a worker
_in_job = threading.Event()


def orphaned() -> bool:
    """This is a worker whose parent died."""
    return _parent is not None and os.getppid() != _parent


def worker_init() -> None:
    """The initializer of a command's worker process (see the module docstring)."""
    global _parent
    forget()
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    os.setpgid(0, 0)
    _parent = os.getppid()
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
        prctl.argtypes = (ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong)
        prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the idle check below still ends an orphan
        pass
    if orphaned():  # the parent died before the request took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, name="dsa-mj-orphan-check", daemon=True).start()


def _watch_parent() -> None:
    while True:
        time.sleep(ORPHAN_POLL_S)
        if orphaned() and not _in_job.is_set():
            os._exit(1)


@contextlib.contextmanager
def worker_job() -> Iterator[None]:
    """One job in a worker: an orphaned worker exits when it ends (its result is written by
    then; nobody is left to receive the return value)."""
    _in_job.set()
    try:
        yield
    finally:
        _in_job.clear()
        if orphaned():
            os._exit(1)
