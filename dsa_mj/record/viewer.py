"""``dsa-mj view``: a run's recording in the rerun viewer shipped in the rerun-sdk wheel: the
native window, or with ``--web`` served to a browser (:mod:`dsa_mj.record.web`) for a machine
without a display (the lab rig's host, reached over ssh)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from dsa_mj.record.reader import DamagedRecording, recording_path
from dsa_mj.record.salvage import read_chunks
from dsa_mj.record.web import serve_web, viewer_executable
from dsa_mj.runtime.servers import DEFAULT_WEB_HOST, DEFAULT_WEB_PORT


def has_display() -> bool:
    """Whether a native viewer window can open here (on Linux: DISPLAY or WAYLAND_DISPLAY set)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(run: Path | str, *, web: bool = False, port: int = DEFAULT_WEB_PORT, host: str = DEFAULT_WEB_HOST,
         executable: Path | str | None = None) -> int:
    """Open RUN/recording.rrd (or the given .rrd) in the rerun viewer; return its exit code.

    web: serve the web viewer instead, on ``host``:``port`` (and ``port`` + 1 for its data), until
        Ctrl-C (:func:`dsa_mj.record.web.serve_web`; the URL to open is printed).
    Without ``web`` on a machine with no display: one line saying to use ``--web``, exit code 2.
    The file is checked first: a missing or damaged one is refused in one line
    (FileNotFoundError, :class:`DamagedRecording`; ``dsa-mj export`` salvages a damaged one), one
    without its footer (a killed run) opens with a one-line warning.
    """
    path = recording_path(run)
    _, check = read_chunks(path)
    if check.damaged:
        raise DamagedRecording(f"damaged recording {check.summary()}; `dsa-mj export {run}` keeps what "
                               "decodes")
    if not check.whole:
        print(f"view: warning: {check.summary()}", file=sys.stderr)
    if web:
        return serve_web(path, port=port, host=host, executable=executable)
    if not has_display():
        print(f"dsa-mj view: no display here (DISPLAY / WAYLAND_DISPLAY unset): use "
              f"`dsa-mj view --web {run}` and open the printed URL in a browser", file=sys.stderr)
        return 2
    exe = Path(executable) if executable is not None else viewer_executable()
    try:
        return subprocess.call([str(exe), str(path)])
    except KeyboardInterrupt:
        return 130
