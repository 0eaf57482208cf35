"""Atomic run folders: a run replaces ``OUT/NAME`` only when it is complete.

    with RunFolder(out, name) as folder:      # locks OUT/NAME.lock, makes the staging folder
        ...write into folder.path...            # OUT/.NAME.partial-<pid>-<random>
        folder.write_json("result.json", result)  # atomically (dsa_mj/runtime/files.py)
        folder.commit()                         # OUT/NAME is now this run

Without ``commit()`` (an exception, a kill) the previous complete run stays in ``OUT/NAME`` and
this run's files stay in its staging folder, marked by a ``PARTIAL`` file, until the next run of
NAME starts (which removes it). An interrupted run that the caller keeps, ``set_aside("interrupted",
note)``, becomes ``OUT/NAME.interrupted`` (still marked ``PARTIAL``), beside the untouched
``OUT/NAME``.

**Lock.** ``OUT/NAME.lock`` is held with ``fcntl.flock`` for the whole run and holds the pid, host
and start time; a second run into the same folder (another process, or this one) is refused with
:class:`RunFolderBusy`, one line naming the holder. The kernel releases the lock when the process
dies, SIGKILL included.

**Commit.** A staging folder's name says what it is: ``.NAME.partial-*`` is a run in progress
(or one that failed or was killed), ``.NAME.complete-*`` a finished run on its way into place.
What a SIGKILL at each step leaves (:func:`recover` runs at the start of the next run of NAME,
under the lock):

1. fsync the staging folder's files and folders, remove ``PARTIAL``, rename the folder to
   ``.NAME.complete-<pid>-<random>`` (fsynced). Killed before the rename: ``OUT/NAME`` is the old
   complete run, the staging folder is partial by its name (and by ``PARTIAL`` until its
   removal); ``recover`` deletes it. Killed after: the same, but the run is complete;
   ``recover`` finishes its commit (steps 2-4).
2. rename ``OUT/NAME`` (if there is one) aside to ``OUT/.NAME.old-<pid>-<random>``. Killed after:
   ``OUT/NAME`` is missing, the old run is aside, the new one complete; ``recover`` finishes the
   commit.
3. rename the complete folder to ``OUT/NAME``. Killed after: ``OUT/NAME`` is the new complete run;
   ``recover`` deletes the old one aside.
4. delete the old one aside.

Each rename is atomic on one file system (the staging folder sits beside its target for that), so
``OUT/NAME`` is at every moment absent (between steps 2 and 3 only), the old complete run or the
new complete run: never a mix, never a partial run.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import os
import shutil
import socket
import tempfile
from pathlib import Path
from typing import Any

from dsa_mj.runtime.files import atomic_write_json, fsync_dir, umask

PARTIAL_MARKER = "PARTIAL"
_PARTIAL_INFIX = ".partial-"
_COMPLETE_INFIX = ".complete-"
_OLD_INFIX = ".old-"


class RunFolderError(RuntimeError):
    """A run folder cannot be made or replaced; the message is one line."""


class RunFolderBusy(RunFolderError):
    """Another run holds the folder's lock."""


def _holder(lock_path: Path) -> str:
    try:
        info = json.loads(lock_path.read_text() or "{}")
    except (OSError, ValueError):
        return "another run"
    return (f"another run (pid {info.get('pid', '?')} on {info.get('host', '?')}, "
            f"started {info.get('started', '?')})")


class FolderLock:
    """An exclusive flock on ``path`` holding who took it (pid, host, start); the file is removed
    on release. ``what`` names the thing locked in the one-line :class:`RunFolderBusy` message.
    Also a context manager (reproduce holds one on its output folder)."""

    def __init__(self, path: Path, what: str):
        self.path, self.what = path, what
        self.fd: int | None = None

    def acquire(self) -> None:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise RunFolderBusy(f"{self.what} is in use by {_holder(self.path)}: wait for it to finish "
                                    f"or choose another output folder") from None
            except BaseException:
                os.close(fd)
                raise
            try:  # the file we locked may have been removed by its previous holder meanwhile
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self.fd = fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still held: the next run makes a fresh file
        finally:
            os.close(self.fd)  # releases the flock
            self.fd = None

    def __enter__(self) -> FolderLock:
        try:
            self.acquire()
        except OSError as e:
            raise RunFolderError(f"cannot lock {self.path}: {e.strerror or e}") from None
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _fsync_tree(root: Path) -> None:
    for folder, _dirs, files in os.walk(root):
        for f in files:
            fd = os.open(Path(folder) / f, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(Path(folder))


def _replace(out: Path, target: Path, new: Path, aside: Path) -> None:
    """``new`` becomes ``target``: an existing ``target`` is renamed to ``aside`` first, then
    deleted (steps 2-4 of the module docstring)."""
    moved = False
    if target.exists() or target.is_symlink():
        os.rename(target, aside)
        moved = True
    os.rename(new, target)
    fsync_dir(out)
    if moved:
        shutil.rmtree(aside, ignore_errors=True)


def _promote(out: Path, name: str, complete: Path) -> None:
    """Steps 2-4: the complete staging folder ``complete`` becomes ``out/name``."""
    _replace(out, out / name, complete, out / complete.name.replace(_COMPLETE_INFIX, _OLD_INFIX, 1))


def recover(out: str | Path, name: str) -> None:
    """Finish what a killed run of NAME left in ``out`` (see the module docstring): a complete run
    (``.NAME.complete-*``) is moved into place; partial runs and old runs moved aside are deleted.
    Call only while holding NAME's lock (:class:`RunFolder` does)."""
    out = Path(out)
    complete = sorted(out.glob(f".{name}{_COMPLETE_INFIX}*"), key=lambda p: p.stat().st_mtime)
    if complete:  # one at most, unless this function was killed too: the newest wins
        _promote(out, name, complete[-1])
    for pattern in (_COMPLETE_INFIX, _PARTIAL_INFIX, _OLD_INFIX):
        for p in out.glob(f".{name}{pattern}*"):
            shutil.rmtree(p, ignore_errors=True)


class RunFolder:
    """The folder of one run, ``OUT/NAME``, replaced atomically (see the module docstring).

    ``path``: where the run writes: the staging folder until :meth:`commit`, ``target`` after.
    ``committed``: True once the run replaced ``target``. Errors are :class:`RunFolderError`
    (:class:`RunFolderBusy` for a folder in use), one line each.
    """

    def __init__(self, out: str | Path, name: str):
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"run folder name {name!r} must be a plain, non-hidden name")
        self.out = Path(out)
        self.name = name
        self.target = self.out / name
        self.staging: Path | None = None
        self.committed = False
        self.kept: Path | None = None  #: where :meth:`set_aside` put an unfinished run
        self._lock = FolderLock(self.out / f"{name}.lock", str(self.target))

    @property
    def path(self) -> Path:
        """Where the run's files go now."""
        if self.committed:
            return self.target
        if self.kept is not None:
            return self.kept
        if self.staging is None:
            raise RuntimeError("RunFolder.path outside its `with` block")
        return self.staging

    def __enter__(self) -> RunFolder:
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            if not self.out.is_dir():
                raise NotADirectoryError(errno.ENOTDIR, "not a folder")
        except OSError as e:
            raise RunFolderError(f"cannot make the output folder {self.out}: {e.strerror or e}") from None
        try:
            self._lock.acquire()
        except OSError as e:
            raise RunFolderError(f"cannot lock {self._lock.path}: {e.strerror or e}") from None
        try:
            recover(self.out, self.name)
            pid = os.getpid()
            self.staging = Path(tempfile.mkdtemp(prefix=f".{self.name}{_PARTIAL_INFIX}{pid}-", dir=self.out))
            self.staging.chmod(0o777 & ~umask())  # a plain folder's mode once it is OUT/NAME
            info = {"run": self.name, "pid": pid, "host": socket.gethostname(),
                    "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                    "note": f"an incomplete run of {self.name}: it never replaced {self.target}; the next "
                            f"run of {self.name} removes this folder"}
            atomic_write_json(self.staging / PARTIAL_MARKER, info)
        except BaseException as e:
            self._lock.release()
            if isinstance(e, OSError):
                raise RunFolderError(f"cannot prepare the run folder {self.target}: "
                                     f"{e.strerror or e}") from None
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()  # not committed: the previous run stays, this one stays marked partial

    def write_json(self, relative: str | Path, obj: Any) -> Path:
        """``obj`` as JSON at ``path / relative``, atomically; the file's path. A write the disk
        refuses (full, ...) is a :class:`RunFolderError` naming the file; the old file stays."""
        p = self.path / relative
        try:
            atomic_write_json(p, obj)
        except OSError as e:
            raise RunFolderError(f"cannot write {p}: {e.strerror or e} ({self.target} is "
                                 "unchanged)") from None
        return p

    def mkdir(self, relative: str | Path) -> Path:
        """The folder ``path / relative``, made; a :class:`RunFolderError` if it cannot be."""
        p = self.path / relative
        try:
            p.mkdir()
        except OSError as e:
            raise RunFolderError(f"cannot make {p}: {e.strerror or e} ({self.target} is unchanged)") from None
        return p

    def discard(self) -> None:
        """Delete this unfinished run's staging folder (a run refused for bad input: nothing in it
        is worth keeping); ``target`` is untouched."""
        if self.staging is not None and not self.committed:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None

    def set_aside(self, suffix: str, note: str) -> Path:
        """Keep this unfinished run (interrupted: it holds every tick up to the interrupt) as
        ``OUT/NAME.SUFFIX``, replacing an earlier one, and leave ``target`` (the previous complete
        run) untouched. Its ``PARTIAL`` marker stays, with ``note`` saying why; the folder's path."""
        if self.committed:
            raise RuntimeError("RunFolder.set_aside() after commit()")
        if self.staging is None or self._lock.fd is None:
            raise RuntimeError("RunFolder.set_aside() outside its `with` block")
        if not suffix or "/" in suffix:
            raise ValueError(f"suffix {suffix!r} must be a plain name")
        staging, kept = self.staging, self.out / f"{self.name}.{suffix}"
        try:
            marker = json.loads((staging / PARTIAL_MARKER).read_text())
            atomic_write_json(staging / PARTIAL_MARKER, {**marker, "note": note})
            _fsync_tree(staging)
            _replace(self.out, kept, staging, self.out / staging.name.replace(_PARTIAL_INFIX, _OLD_INFIX, 1))
        except OSError as e:
            raise RunFolderError(f"cannot keep the unfinished run as {kept}: {e.strerror or e}") from None
        self.staging = None
        self.kept = kept
        return kept

    def commit(self) -> Path:
        """Replace ``target`` with this run (steps 1-4 of the module docstring); ``target``."""
        if self.committed:
            return self.target
        if self.staging is None or self._lock.fd is None:
            raise RuntimeError("RunFolder.commit() outside its `with` block")
        staging, target = self.staging, self.target
        try:
            _fsync_tree(staging)  # 1. durable before it counts as complete
            (staging / PARTIAL_MARKER).unlink()
            # the same unique suffix, a name nothing has: no empty "complete" folder can ever exist
            complete = self.out / staging.name.replace(_PARTIAL_INFIX, _COMPLETE_INFIX, 1)
            os.rename(staging, complete)  # the run is complete from here on
            fsync_dir(self.out)
            _promote(self.out, self.name, complete)  # 2.-4.
        except OSError as e:
            raise RunFolderError(f"cannot replace {target} with the finished run: "
                                 f"{e.strerror or e}") from None
        self.committed = True
        self.staging = None
        return target
