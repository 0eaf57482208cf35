"""``dsa-mj rig emulate`` in a child process of a benchmark (its own interpreter: no shared GIL), and
the address it printed on its first line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EMULATE = [sys.executable, "-m", "dsa_mj.cli", "rig", "emulate"]


def start_emulator(args: list[str], *, under: list[str] = (), stderr=None):
    """``under + dsa-mj rig emulate + args`` (``under``: e.g. ``taskset -c 0``); (the process, host,
    port, its first line) once it listens; SystemExit with that line if it did not start."""
    proc = subprocess.Popen([*under, *EMULATE, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=stderr,
                            text=True)
    line = proc.stdout.readline()
    if "listening on" not in line:
        proc.kill()
        raise SystemExit(f"the emulator did not start: {line!r}")
    host, port = line.split("listening on ", 1)[1].split(",", 1)[0].rsplit(":", 1)
    return proc, host, int(port), line
