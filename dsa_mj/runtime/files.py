"""Files written atomically: a reader, or a kill at any moment, sees the old content or the new
one, never a part.

    atomic_write(path, lambda f: np.savez(f, x=x))   # any writer of an open binary file
    atomic_write(path, lambda f: np.savetxt(f, a), text=True)
    atomic_write_bytes(path, data); atomic_write_text(path, text); atomic_write_json(path, obj)

Each writes a temporary file beside ``path`` (``.NAME.<random>.tmp``, same folder, so on one file
system), fsyncs it, gives it a plain file's mode (0666 less the umask, not the temporary file's
0600), renames it over ``path`` with ``os.replace`` and fsyncs the folder, so the new name is on
disk too. On any error (an interrupt included) the temporary file is removed and ``path`` is as it
was. A kill leaves at most a ``.NAME.*.tmp`` beside it, which no reader takes for ``NAME``.

:func:`write_failure` tells a write the disk refused (full, over quota, a file too large, read-only,
an I/O error) from other errors: the commands turn it into one line (dsa_mj/runtime/runfolder.py).

No project imports.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

#: what a temporary file's name ends with
TEMPORARY_SUFFIX = ".tmp"
#: the errno values of a write the disk refused: full, over quota, a file too large, read-only, I/O
WRITE_FAILURES = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


def write_failure(error: BaseException) -> str | None:
    """The one-line reason ("No space left on device") if ``error`` (or the error it was raised from)
    is a write the disk refused (an OSError with an errno of :data:`WRITE_FAILURES`), else None."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in WRITE_FAILURES:
            return error.strerror or os.strerror(error.errno)
        error = error.__cause__ or error.__context__
    return None


def fsync_dir(path: str | Path) -> None:
    """Make the entries of folder ``path`` (new names, renames, removals) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def umask() -> int:
    """The process's file mode creation mask (read without changing it for good)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[IO[Any]], object], *, text: bool = False) -> Path:
    """``write(f)`` fills an open file that becomes ``path`` atomically (module docstring): binary,
    or with ``text`` UTF-8 text. The writer must not close ``f``. Returns ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") if text else os.fdopen(fd, "wb") as f:
            os.fchmod(fd, 0o666 & ~umask())
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """``data`` as the content of ``path``, written atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """``text`` (UTF-8) as the content of ``path``, written atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(text), text=True)


def atomic_write_json(path: str | Path, obj: Any, **dumps: Any) -> Path:
    """``obj`` as indented JSON (``json.dumps(obj, indent=2, **dumps)``, one trailing newline),
    written atomically (:func:`atomic_write`)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, **dumps) + "\n")
