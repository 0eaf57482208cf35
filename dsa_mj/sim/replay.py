"""A recorded force on the lens, replayed by the plant tick by tick (the ``[disturbance]`` table).

File format (``.npz``, read with ``allow_pickle=False``):

* ``force_N``: float64 (N,), the force on the lens over tick n (held as a command is: the timing
  contract, dsa_mj/rig.py), N;
* ``fs_hz``: the tick rate it was recorded at, Hz (must equal the rig's fs);
* ``description``: one line saying where it came from (e.g. "unexplained part of Tr1 on ...").

Tick 0 is the rig's reset (the start of a run); after the last sample the force is 0. The plant
applies it as a generalised force on the fine joint, i.e. between the lens and the carriage, where
the coil's force acts: a force on the lens whose reaction on the 8.5 kg carriage is negligible
(m_f / m_c ~ 1e-4). dsa_mj/twin/check.py writes such files; a configuration replays one with

    [disturbance]
    file = "unexplained_tr1.npz"   # relative to the TOML file's folder
    scale = 1.0

This module never imports mujoco.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsa_mj.params import ConfigError, DisturbanceParams
from dsa_mj.runtime.files import atomic_write


def save_lens_force(path: str | Path, force_N: np.ndarray, fs_hz: float, description: str = "") -> Path:
    """Write a replay file; returns its path. force_N: (N,) N per tick; fs_hz: Hz."""
    force = np.ascontiguousarray(force_N, dtype=float)
    if force.ndim != 1 or force.size == 0 or not np.isfinite(force).all():
        raise ValueError("force_N must be a non-empty 1-D array of finite forces (N)")
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ValueError(f"fs_hz must be a positive number, got {fs_hz!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # into an open file: np.savez would append .npz to a name without it
    return atomic_write(path, lambda fh: np.savez(fh, force_N=force, fs_hz=np.float64(fs_hz),
                                                  description=np.str_(description)))


def load_lens_force(p: DisturbanceParams, fs_hz: float) -> np.ndarray | None:
    """The force per tick (N) that ``p`` configures, scaled; None when no file is configured.

    Raises ConfigError (one line) for a missing or malformed file or a different tick rate.
    """
    if not p.file:
        return None
    path = Path(p.file)
    try:
        with np.load(path, allow_pickle=False) as z:
            force = np.asarray(z["force_N"], dtype=float)
            fs_file = float(z["fs_hz"])
    except FileNotFoundError as e:
        raise ConfigError(f"disturbance.file not found: {path}") from e
    except (KeyError, ValueError, OSError) as e:
        raise ConfigError(f"disturbance.file {path}: not a lens-force replay file ({e})") from e
    if force.ndim != 1 or not np.isfinite(force).all():
        raise ConfigError(f"disturbance.file {path}: force_N must be a 1-D array of finite forces")
    if fs_file != fs_hz:
        raise ConfigError(f"disturbance.file {path} was recorded at {fs_file:g} Hz; the rig runs at "
                          f"{fs_hz:g} Hz")
    return force * p.scale


def describe(path: str | Path) -> str:
    """The ``description`` line of a replay file."""
    with np.load(Path(path), allow_pickle=False) as z:
        return str(z["description"])
