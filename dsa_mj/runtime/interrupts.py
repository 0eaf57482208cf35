"""SIGINT and SIGTERM end the whole command, the same way.

Python turns SIGINT (Ctrl-C) into a KeyboardInterrupt in the main thread; SIGTERM (``kill``, a job
scheduler, ``timeout``) kills the process outright, with no cleanup: an armed rig keeps its last
command until the target's watchdog fires, a recording loses its end. Inside :class:`Interrupts`
both raise :class:`Interrupted` (a KeyboardInterrupt: every ``except KeyboardInterrupt`` path, such
as the loop's "interrupted" stop, treats them alike), and the first signal is remembered so that a
long command can ask :func:`interrupt_requested` before it starts another run, and exit with
130 (SIGINT) or 143 (SIGTERM), the shell's 128 + signal number::

    with Interrupts() as interrupts:
        for job in jobs:
            if interrupts.requested:        # a run caught the interrupt and ended cleanly
                break                       # no further run starts
            run(job)
    return interrupts.exit_code or 0

or all of it at once for a command line: ``sys.exit(run_command(main, argv))``.

Cleanup that must not be cut short (disarming a rig, closing a recording) runs in
``with shielded():``: a first interrupt arriving inside is held and raised when the block ends;
a further one (the command is stopping already, e.g. the cleanup of the first) is only counted.
Outside shielded blocks every signal raises, so a second Ctrl-C still ends a stuck command. The
exit code is always the first signal's.

A signal the process was started with ignored (``SIG_IGN``: a background job of a script, ``nohup``,
``trap "" INT``) stays ignored, as POSIX has it: :class:`Interrupts` handles only the signals
that are not.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

#: the signals that end a command, and the exit code each gives (128 + signal number)
SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which, ``exit_code`` is 130 or 143."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return exit_code_for(self.signum)


def exit_code_for(signum: int) -> int:
    """The exit code of a command ended by signal ``signum``: 128 + its number."""
    return 128 + int(signum)


_active: Interrupts | None = None
_requested: int | None = None  # a stop requested without a signal (request_stop)
_listeners: list[Callable[[int], None]] = []  # on_interrupt's callbacks


class Interrupts:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` in the main thread (held
    inside :func:`shielded` blocks); the previous handlers come back at its end. Install it in
    the main thread only (Python runs signal handlers there). Nested blocks share one state.
    ``signals``: the signals it handles (default both; a worker process whose parent forwards
    one signal to it handles that one only, see dsa_mj/cli/reproduce.py). A signal ignored when
    the block starts (``SIG_IGN``, inherited) is left ignored.

    ``signum``: the first signal received (None before), ``requested``: any received, ``count``:
    how many, ``exit_code``: 130 / 143 once requested, else None.
    """

    def __init__(self, signals: tuple[int, ...] = SIGNALS) -> None:
        self.signals = tuple(signals)
        self.signum: int | None = None
        self.count = 0
        self._shield = 0
        self._pending: int | None = None
        self._previous: dict[int, Any] = {}
        self._outer: Interrupts | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int | None:
        return None if self.signum is None else exit_code_for(self.signum)

    def check(self) -> None:
        """Raise :class:`Interrupted` if an interrupt was requested (a caller that caught it
        asks again before starting more work)."""
        if self.signum is not None:
            raise Interrupted(self.signum)

    def __enter__(self) -> Interrupts:
        global _active
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("Interrupts must be installed in the main thread (signal handlers run there)")
        if _active is not None:  # nested: share the outer state
            self._outer = _active
            return _active
        self._previous = {s: signal.signal(s, self._handle) for s in self.signals
                          if signal.getsignal(s) is not signal.SIG_IGN}
        _active = self
        return self

    def __exit__(self, *exc) -> None:
        global _active
        if self._outer is not None:
            self._outer = None
            return
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}
        _active = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        first = self.signum is None
        if first:
            self.signum = signum
        _tell_listeners(signum)
        if self._shield:  # held; raised at the block's end if it is the command's first interrupt
            if first:
                self._pending = signum
            return
        raise Interrupted(signum)

    def take(self) -> None:
        """The caller stops for the held signal itself: it is not raised at the shield's end."""
        self._pending = None

    @contextlib.contextmanager
    def shield(self) -> Iterator[None]:
        """Hold signals during the block; raise the first one held when it ends (also when the
        block raised something else: the interrupt wins, chained to it)."""
        self._shield += 1
        try:
            yield
        except BaseException as e:
            self._shield -= 1
            if self._shield == 0 and self._pending is not None:
                signum, self._pending = self._pending, None
                if not isinstance(e, KeyboardInterrupt):  # an interrupt on its way already is it
                    raise Interrupted(signum) from e
            raise
        self._shield -= 1
        if self._shield == 0 and self._pending is not None:
            signum, self._pending = self._pending, None
            raise Interrupted(signum)


def accept_interrupt() -> None:
    """The interrupt that arrived was the command's expected end (a server that runs until Ctrl-C:
    ``dsa-mj view --web``, ``--keep-serving`` after a finished run): forget it, so the command
    exits with its own code (0), not 130 / 143."""
    if _active is not None:
        _active.signum, _active.count, _active._pending = None, 0, None


def forget() -> None:
    """Drop the :class:`Interrupts` block in force without restoring anything: for a forked child
    (dsa_mj/workers.py), which inherits the parent's block but not its place in the stack."""
    global _active
    _active = None


def active() -> Interrupts | None:
    """The :class:`Interrupts` block in force in this process, if any."""
    return _active


def request_stop(signum: int | None) -> None:
    """Stop this process's runs as if ``signum`` had arrived, from any thread: for code no signal
    reaches (a dask worker runs its task in a thread of its own; reproduce calls this in each
    worker with ``client.run``). :func:`interrupt_requested`, :func:`requested_signal`,
    :func:`check_interrupt` and :func:`stop_requested` honour it, in every thread. None withdraws
    the request."""
    global _requested
    _requested = None if signum is None else int(signum)
    if signum is not None:
        _tell_listeners(int(signum))


def _tell_listeners(signum: int) -> None:
    for callback in tuple(_listeners):
        try:
            callback(signum)
        except Exception:  # a listener must not raise; if one does, the signal still stands
            continue


@contextlib.contextmanager
def on_interrupt(callback: Callable[[int], None]) -> Iterator[None]:
    """Within the block, ``callback(signum)`` is called the moment SIGINT or SIGTERM arrives (from
    the signal handler, in the main thread, before the signal is held or raised) or a stop is
    requested (:func:`request_stop`, from the thread that asks): for a loop that runs outside the
    interpreter and must hear of it within its tick, not at the next look of a polling thread
    (hw/rigloop.py sets its kernel's stop flag). The callback must be short and must not raise."""
    _listeners.append(callback)
    try:
        yield
    finally:
        _listeners.remove(callback)


def interrupt_requested() -> bool:
    """True once SIGINT or SIGTERM arrived inside an :class:`Interrupts` block (or a stop was
    requested, :func:`request_stop`)."""
    return _requested is not None or (_active is not None and _active.requested)


def requested_signal() -> int | None:
    """The first signal received inside the :class:`Interrupts` block in force (or the one a
    stop was requested for), or None."""
    if _active is not None and _active.signum is not None:
        return _active.signum
    return _requested


def check_interrupt() -> None:
    """Raise :class:`Interrupted` if SIGINT or SIGTERM arrived (or a stop was requested): call it
    before starting a run (a run that caught the interrupt ended cleanly; nothing further may
    start)."""
    signum = requested_signal()
    if signum is not None:
        raise Interrupted(signum)


def stop_requested() -> bool:
    """For a loop that runs inside :func:`shielded` and stops itself at a safe point (the 20 kHz
    loop: between ticks, between compiled segments, never inside numba's dispatcher, where an
    exception raised by a signal handler becomes a SystemError): True once SIGINT or SIGTERM
    arrived. The caller then takes charge of stopping: the held signal is not raised again at
    the end of the shielded block (:func:`interrupt_requested` stays True)."""
    if _active is not None and _active.signum is not None:
        _active.take()
        return True
    return _requested is not None


def signal_name(signum: int) -> str:
    """'SIGINT', 'SIGTERM', ..."""
    return signal.Signals(signum).name


def interruption(error: BaseException) -> int:
    """The signal behind a KeyboardInterrupt: the first one the :class:`Interrupts` block in
    force received, the one an :class:`Interrupted` carries, else SIGINT (Python's own Ctrl-C)."""
    return requested_signal() or getattr(error, "signum", None) or signal.SIGINT


def interrupt_behind(error: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt that ``error`` is or that caused it (its __cause__ / __context__
    chain), else None. A signal handler that raises inside a C extension's call back into Python
    (numba's dispatcher) surfaces as a SystemError caused by the interrupt: still an interrupt."""
    seen: set[int] = set()
    e: BaseException | None = error
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Cleanup that a signal must not cut short: SIGINT / SIGTERM arriving inside are held and
    raised (as :class:`Interrupted`) when the block ends. Inside an :class:`Interrupts` block it
    uses that block's state; elsewhere (main thread only; in other threads no signal arrives
    anyway) it installs holding handlers for the block."""
    if _active is not None:
        with _active.shield():
            yield
        return
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    with Interrupts() as interrupts, interrupts.shield():
        yield


def run_command(main: Callable[..., int | None], *args: Any, prog: str = "dsa-mj") -> int:
    """``main(*args)`` inside :class:`Interrupts`; its exit code, or after SIGINT / SIGTERM one line
    on stderr and 130 / 143 (also when ``main`` caught the interrupt and returned normally)."""
    with Interrupts() as interrupts:
        try:
            code = main(*args)
        except BaseException as e:
            cause = interrupt_behind(e) if not isinstance(e, SystemExit) else None
            if cause is None:
                raise
            signum = interruption(cause)  # the first one
            print(f"{prog}: interrupted by {signal.Signals(signum).name}", file=sys.stderr, flush=True)
            return exit_code_for(signum)
        if interrupts.requested:
            print(f"{prog}: interrupted by {signal.Signals(interrupts.signum).name}", file=sys.stderr,
                  flush=True)
            return interrupts.exit_code
        return 0 if code is None else int(code)
