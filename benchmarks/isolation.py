"""For timing studies on a machine without isolated cores: what ``isolcpus=N`` does at boot on a rig
host, for the length of a ``with`` block."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


@contextlib.contextmanager
def isolated(cpu: int):
    """Every task of the machine that may run elsewhere moved off ``cpu`` (and back at the end);
    this process and its children keep every CPU (they place their own threads)."""
    everything = os.sched_getaffinity(0) | {cpu}
    os.sched_setaffinity(0, everything)
    moved: dict[int, set[int]] = {}
    own = {os.getpid()}
    for task in Path("/proc").glob("[0-9]*/task/[0-9]*"):
        tid = int(task.name)
        if int(task.parent.parent.name) in own:
            continue
        try:
            allowed = os.sched_getaffinity(tid)
            if cpu in allowed and len(allowed) > 1:
                os.sched_setaffinity(tid, allowed - {cpu})
                moved[tid] = allowed
        except OSError:  # ended, or a per-CPU kernel thread: stays
            continue
    print(f"isolated CPU {cpu}: {len(moved)} tasks moved off it for the runs", flush=True)
    try:
        yield
    finally:
        for tid, allowed in moved.items():
            try:
                os.sched_setaffinity(tid, allowed)
            except OSError:
                continue
