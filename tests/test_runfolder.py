"""Atomic run folders: a run replaces OUT/NAME only when complete; a lock
refuses a second run; a SIGKILL at any step of a real child process leaves the old complete run or
the new complete one, never a mix.

Before (experiments/common.py): a run wrote straight into OUT/NAME, so a killed re-run left the old
complete result.json beside a new partial recording (the old recording gone), and two runs into one
folder overwrote each other silently. These tests fail there: dsa_mj.runtime.runfolder did not exist."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dsa_mj.runtime.runfolder import (
    PARTIAL_MARKER,
    RunFolder,
    RunFolderBusy,
    RunFolderError,
    recover,
)

NAME = "fast_positioning"
FILES = {"part0.txt", "part1.txt", "part2.txt", "result.json"}

# A run in a child process that announces each step that touches the folder (file writes, the
# marker's removal, every rename / replace / rmtree) and waits for "go" on stdin before going on,
# so that the parent can SIGKILL it exactly after any step.
CHILD = r"""
import os, re, shutil, sys
from pathlib import Path
import dsa_mj.runtime.runfolder as rf

out, name, tag = sys.argv[1:4]

def step(what):
    print(what, flush=True)
    if sys.stdin.readline() != "go\n":
        sys.exit(3)

def announced(fn, label):
    def wrapper(*args, **kw):
        # without the unique suffixes: .NAME.partial-<pid>-<random>, .result.json.<random>.tmp
        names = " ".join(re.sub(r"\.[a-z0-9_]{8}\.tmp$", ".tmp", Path(a).name.split("-")[0])
                         for a in args[:2])
        step(f"{label}-before {names}")
        out = fn(*args, **kw)
        step(f"{label}-after {names}")
        return out
    return wrapper

os.rename = announced(os.rename, "rename")
os.replace = announced(os.replace, "replace")
rf.shutil.rmtree = announced(shutil.rmtree, "rmtree")
unlink = Path.unlink
def unlink_announced(self, *a, **kw):
    unlink(self, *a, **kw)
    if self.name == rf.PARTIAL_MARKER:
        step("unlink-after PARTIAL")
Path.unlink = unlink_announced

with rf.RunFolder(out, name) as f:
    step("locked")
    for k in range(3):
        (f.path / f"part{k}.txt").write_text(tag)
        step(f"wrote part{k}")
    f.write_json("result.json", {"tag": tag})
    step("commit")
    f.commit()
step("done")
"""


def _child(out: Path, tag: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CHILD, str(out), NAME, tag], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=os.environ.copy())


def _run_to_end(out: Path, tag: str) -> list[str]:
    """The child's steps, each answered with go, to the end."""
    p = _child(out, tag)
    events = []
    for line in p.stdout:
        events.append(line.strip())
        p.stdin.write("go\n")
        p.stdin.flush()
    assert p.wait(timeout=30) == 0
    return events


def _contents(folder: Path) -> str | None:
    """The tag of a complete run folder; None if ``folder`` is absent; AssertionError if mixed."""
    if not folder.exists():
        return None
    files = {p.name for p in folder.iterdir()}
    assert files == FILES, f"not a complete run: {sorted(files)}"
    tags = {(folder / f).read_text() for f in FILES - {"result.json"}}
    tags.add(json.loads((folder / "result.json").read_text())["tag"])
    assert len(tags) == 1, f"a mix of runs: {tags}"
    return tags.pop()


def _hidden(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def steps(tmp_path_factory) -> list[str]:
    """Every step a run of NAME takes when OUT/NAME already holds a complete run."""
    out = tmp_path_factory.mktemp("steps")
    _run_to_end(out, "A")
    events = _run_to_end(out, "B")
    assert _contents(out / NAME) == "B" and _hidden(out) == []
    return events


def test_a_complete_run_replaces_the_previous_one_and_leaves_nothing_else(tmp_path):
    _run_to_end(tmp_path, "A")
    assert _contents(tmp_path / NAME) == "A"
    _run_to_end(tmp_path, "B")
    assert _contents(tmp_path / NAME) == "B"
    assert sorted(p.name for p in tmp_path.iterdir()) == [NAME]  # no staging, old run or lock file


def test_sigkill_after_every_step_leaves_the_old_or_the_new_complete_run(tmp_path, steps):
    """For each step of a re-run (every file write, the marker's removal, each rename), a real
    SIGKILL right after it: OUT/NAME is then the old complete run A, the new complete run B, or
    (only between the two renames of the commit) absent, with both complete runs beside it; never a
    mix, never partial. The next run's start leaves A if B was killed before it was complete (its
    staging folder renamed .complete-), B after."""
    complete = steps.index(f"rename-after .{NAME}.partial .{NAME}.complete")
    gone = steps.index(f"rename-after {NAME} .{NAME}.old")
    back = steps.index(f"rename-after .{NAME}.complete {NAME}")
    assert complete < gone < back
    for k in range(len(steps) - 1):  # after each step but "done"
        out = tmp_path / f"kill_{k}"
        _run_to_end(out, "A")
        p = _child(out, "B")
        for _ in range(k):
            p.stdout.readline()
            p.stdin.write("go\n")
            p.stdin.flush()
        assert p.stdout.readline().strip() == steps[k]
        p.send_signal(signal.SIGKILL)  # it waits for "go" right after step k
        p.wait(timeout=30)
        now = _contents(out / NAME)
        assert now in ("A", "B") or (now is None and gone <= k < back), (steps[k], now)
        for h in _hidden(out):
            if ".complete-" in h:
                assert _contents(out / h) == "B", steps[k]  # complete means complete
            elif ".old-" in h:
                assert _contents(out / h) == "A", steps[k]
        recover(out, NAME)  # what the next run's start does (the dead child's lock is free)
        assert _contents(out / NAME) == ("A" if k < complete else "B"), steps[k]
        assert sorted(p.name for p in out.iterdir() if p.name != f"{NAME}.lock") == [NAME], steps[k]


def test_a_folder_in_use_is_refused_with_one_line_naming_the_holder(tmp_path):
    """Before: two runs into one folder overwrote each other silently."""
    p = _child(tmp_path, "A")
    while p.stdout.readline().strip() != "locked":  # it holds the lock, waiting for "go"
        p.stdin.write("go\n")
        p.stdin.flush()
    with pytest.raises(RunFolderBusy) as e:
        with RunFolder(tmp_path, NAME):
            pass
    msg = str(e.value)
    assert "\n" not in msg and f"pid {p.pid}" in msg and "in use" in msg and NAME in msg
    p.send_signal(signal.SIGKILL)  # the kernel releases the dead run's lock
    p.wait(timeout=30)
    with RunFolder(tmp_path, NAME) as f:
        assert f.path.name.startswith(f".{NAME}.partial-")
        with pytest.raises(RunFolderBusy):  # the same process, a second time: refused too
            RunFolder(tmp_path, NAME).__enter__()
        (f.path / "x").write_text("y")
        f.commit()
    assert (tmp_path / NAME / "x").read_text() == "y" and not (tmp_path / NAME / PARTIAL_MARKER).exists()


def test_a_failed_run_keeps_the_previous_one_and_is_marked_partial(tmp_path):
    _run_to_end(tmp_path, "A")
    with pytest.raises(RuntimeError, match="experiment failed"), RunFolder(tmp_path, NAME) as f:
        (f.path / "part0.txt").write_text("B")
        staging = f.path
        raise RuntimeError("the experiment failed")
    assert _contents(tmp_path / NAME) == "A"
    marker = json.loads((staging / PARTIAL_MARKER).read_text())
    assert marker["pid"] == os.getpid() and "never replaced" in marker["note"]
    with RunFolder(tmp_path, NAME):  # the lock was released; the next run removes the partial
        assert not staging.exists()


def test_an_output_path_that_is_a_file_is_one_line(tmp_path):
    (tmp_path / "out").write_text("")
    with pytest.raises(RunFolderError, match="cannot make the output folder") as e:
        with RunFolder(tmp_path / "out", NAME):
            pass
    assert "\n" not in str(e.value)
