"""Input files (a ``--config``, a sweep spec) read once, bounded, in bounded time.

:func:`read_input` reads a file's bytes at most :data:`MAX_INPUT_BYTES` (1 MiB: a config or a spec
is a few kB) and refuses more in one line (:class:`InputError`), so ``/dev/zero`` cannot exhaust
memory. A stream (a pipe, ``/dev/stdin``, a process substitution ``<(...)``, a FIFO, a character
device) can be read only once: its bytes are read within :data:`STREAM_TIMEOUT_S` (10 s; a FIFO
nobody writes to is refused in one line, instead of blocking forever) and kept, so that a second
read in the same process (the argument's check, then the load) gets the same bytes and the bytes
parsed are the bytes hashed. A regular file is read afresh each time (it may be rewritten, e.g. by
``calibrate``). No project imports.
"""

from __future__ import annotations

import os
import select
import stat
import time
from pathlib import Path

#: the most bytes an input file may hold
MAX_INPUT_BYTES = 1 << 20
#: how long a stream (pipe, FIFO, character device) may take to deliver all of its bytes, s
STREAM_TIMEOUT_S = 10.0
_CHUNK = 1 << 16

_streams: dict[tuple[str, int, int], bytes] = {}  # each stream's bytes, by (absolute path, device, inode)


class InputError(ValueError):
    """An input file that cannot be read, in one line naming it."""


def read_input(path: str | Path, what: str = "input", timeout_s: float = STREAM_TIMEOUT_S) -> bytes:
    """The bytes of the file at ``path`` (``what`` names it in the messages: "config", "sweep
    spec"). InputError for a missing file, a folder, an unreadable one, more than
    :data:`MAX_INPUT_BYTES`, or a stream that does not end within ``timeout_s``."""
    path = Path(path)
    try:  # a stream is known by what it is (a pipe's inode), not only by its name (/dev/fd/N recurs)
        st = os.stat(path)
        key = (os.path.abspath(path), st.st_dev, st.st_ino)
    except OSError:
        key = None
    if key in _streams:
        return _streams[key]
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO without a writer: the open does not block
    except FileNotFoundError:
        raise InputError(f"{what} file not found: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read {what} {path}: {e.strerror or e}") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise InputError(f"{what} {path} is a folder, not a file")
        stream = not stat.S_ISREG(mode)
        if not stream and os.fstat(fd).st_size > MAX_INPUT_BYTES:
            raise InputError(f"{what} {path} is {os.fstat(fd).st_size} bytes, more than the limit of "
                             f"{MAX_INPUT_BYTES} bytes (1 MiB)")
        raw = _read_bounded(fd, path, what, stream, timeout_s)
    except OSError as e:
        raise InputError(f"cannot read {what} {path}: {e.strerror or e}") from None
    finally:
        os.close(fd)
    if stream and key is not None:
        _streams[key] = raw
    return raw


def _read_bounded(fd: int, path: Path, what: str, stream: bool, timeout_s: float) -> bytes:
    """Up to :data:`MAX_INPUT_BYTES` from ``fd`` until its end; a stream waited for at most
    ``timeout_s`` in all."""
    deadline = time.monotonic() + timeout_s
    parts: list[bytes] = []
    size = 0
    while True:
        if stream:
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            left = deadline - time.monotonic()
            if left <= 0 or not poller.poll(left * 1e3):
                raise InputError(f"{what} {path}: a pipe, FIFO or device that did not end within "
                                 f"{timeout_s:g} s (nothing writing to it?)")
        try:
            chunk = os.read(fd, _CHUNK)
        except BlockingIOError:
            continue
        if not chunk:
            return b"".join(parts)
        parts.append(chunk)
        size += len(chunk)
        if size > MAX_INPUT_BYTES:
            raise InputError(f"{what} {path} holds more than the limit of {MAX_INPUT_BYTES} bytes (1 MiB); "
                             "stopped reading")
