"""``dsa-mj view``: the rerun viewer shipped in the rerun-sdk wheel, on a run's recording."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from dsa_mj.record.reader import DamagedRecording, recording_path
from dsa_mj.record.salvage import read_chunks


def has_display() -> bool:
    """Whether a native viewer window can open here (on Linux: DISPLAY or WAYLAND_DISPLAY set)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_executable() -> Path:
    """The rerun viewer shipped in the rerun-sdk wheel (or $RERUN_CLI_PATH)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
    else:
        spec = importlib.util.find_spec("rerun_cli")
        if spec is None or not spec.submodule_search_locations:
            raise FileNotFoundError("the rerun viewer is missing: pip install 'rerun-sdk>=0.41,<0.42'")
        exe = "rerun.exe" if os.name == "nt" else "rerun"
        path = Path(next(iter(spec.submodule_search_locations))) / exe
    if not path.is_file():
        raise FileNotFoundError(f"the rerun viewer is missing at {path}: reinstall rerun-sdk")
    return path


def view(run: Path | str, *, web: bool = False, executable: Path | str | None = None) -> int:
    """Open RUN/recording.rrd (or the given .rrd) in the rerun viewer; return its exit code.

    web: serve the web viewer instead (``rerun --serve-web``; for machines without a display).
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
    exe = Path(executable) if executable is not None else viewer_executable()
    if not web and not has_display():
        print(f"no display (DISPLAY / WAYLAND_DISPLAY unset): on this machine use "
              f"`{exe} --serve-web {path}` and open the printed URL", file=sys.stderr)
        return 2
    args = [str(exe), *(["--serve-web"] if web else []), str(path)]
    try:
        return subprocess.call(args)
    except KeyboardInterrupt:
        return 130
