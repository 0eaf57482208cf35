"""The twin check's replay on rigs with a repeatable disturbance the model lacks: ``dsa-mj calibrate
--config RIG --twin-trials N`` (the simulated rig: each move a new trial of its seed, the full plan,
the full-length Tr1 and Tr2) on each rig below, and per move the rig's, the twin's and the
twin-with-replay's max |r - x_f| in motion (means over the N moves), whether the replay was kept, and
the figure the twin is judged on: the twin as used (with the replay where kept) against the rig,
on the fresh trials the judgement used and on held-out trials (2N..3N-1) nobody used.

    python -m benchmarks.bench_twin_replay [--seeds 11 12 13] [--trials 4] [--plan full|short] [--out DIR]

The disturbances act on every move from its start (the identification's moves too, as a real rig's
would); the lens forces while the twin check's moves run (0.5-1.05 s after the start).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import signal

from dsa_mj.cli import main as cli
from dsa_mj.cli.calibrate import TWIN_HORIZON_S, TWIN_SEED_OFFSET
from dsa_mj.params import DisturbanceParams, RigParams
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.trajectory.moves import tr1, tr2
from dsa_mj.twin.check import mean_summary, run_on_twin, summarise

PRIOR = RigParams.default()
FS = PRIOR.fs_hz
MOTION_S = (0.5, 1.05)  #: when the full plan's Tr1 and Tr2 move, s after each move's start
TARGET = 0.25  #: the twin as used within this share of the rig's max error in motion


def _lens_force(kind: str, seconds: float = 3.0) -> np.ndarray:
    """A repeatable lens force (N per tick from a move's start), nonzero while the moves run."""
    t = np.arange(round(seconds * FS)) / FS
    lo, hi = MOTION_S
    on = (t > lo) & (t < hi)
    if kind == "drag":  # a cable's drag over the move and a 50 Hz ripple
        F = 2e-3 * np.sin(np.pi * (t - lo) / (hi - lo)) + 1e-3 * np.sin(2 * np.pi * 50 * t)
    elif kind == "noise":  # band-limited 20-500 Hz, the same every move
        F = signal.lfilter(*signal.butter(2, [20.0, 500.0], btype="band", fs=FS),
                           np.random.default_rng(17).standard_normal(t.size))
        F = F * 0.5e-3 / np.std(F)
    else:  # "tones": 1 mN at 80 Hz, 0.5 mN at 150 Hz
        F = 1e-3 * np.sin(2 * np.pi * 80 * t) + 0.5e-3 * np.sin(2 * np.pi * 150 * t)
    return F * on


#: the rigs: name -> (cogging N, lens force kind)
RIGS = {"cogging 5 N + drag and ripple": (5.0, "drag"), "cogging 8 N + lens noise": (8.0, "noise"),
        "lens tones": (0.0, "tones")}


def _rig_file(folder: Path, cogging_N: float, force: str) -> Path:
    save_lens_force(folder / "lens_force.npz", _lens_force(force), FS, f"bench_twin_replay: {force}")
    (folder / "rig.toml").write_text(f'[coarse]\ncogging_N = {cogging_N}\n\n'
                                     '[disturbance]\nfile = "lens_force.npz"\n')
    return folder / "rig.toml"


def _held_out(folder: Path, move: str, twin_seed: int, trials: int, plan: str) -> tuple[float, float]:
    """(as used, without replay): the calibrated twin's mean max |r - x_f| in motion over trials
    2N..3N-1, with the kept replay file and without it, m."""
    t0, rest = TWIN_HORIZON_S[plan]
    traj = {"tr1": tr1, "tr2": tr2}[move](t0)
    cal = RigParams.from_toml(folder / "calibrated.toml")
    with_file = replace(cal, disturbance=DisturbanceParams(file=str(folder / f"unexplained_{move}.npz")))
    out = []
    for params in (with_file, cal):
        runs = [run_on_twin(params, traj, traj.t_end_s + rest, twin_seed, design_params=cal, trial=j)
                for j in range(2 * trials, 3 * trials)]
        summary = mean_summary([summarise(r["e"], r["rel"], traj, cal.fs_hz) for r in runs])
        out.append(summary.max_abs_error_motion_m)
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    p.add_argument("--trials", type=int, default=4)
    p.add_argument("--plan", choices=("full", "short"), default="full")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp(prefix="bench_twin_replay_"))
    for (name, (cogging, force)), seed in zip(RIGS.items(), a.seeds, strict=False):
        folder = out / f"seed{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        rig = _rig_file(folder, cogging, force)
        code = cli.main(["calibrate", "--config", str(rig), "--out", str(folder), "--seed", str(seed),
                         "--plan", a.plan, "--twin-trials", str(a.trials), "--rerun", "off", "--quiet"])
        wall = time.perf_counter() - t0
        result = json.loads((folder / "calibrate" / "result.json").read_text())
        print(f"== {name}, seed {seed}: exit {code}, {wall:.0f} s ==")
        for move in ("tr1", "tr2"):
            m = result["sim"]["twin"].get(move)
            if m is None:
                print(f"  {move}: not checked")
                continue
            key = "max_abs_error_motion_m"
            rig, twin, rep = m["rig"][key], m["twin"][key], m["twin_replay"][key]
            used = rep if m["replay"]["kept"] else twin
            met = "met" if abs(used / rig - 1) <= TARGET else "not met"
            print(f"  {move.capitalize()}: {m['replay']['verdict']}; as used {100 * (used / rig - 1):+.1f} % "
                  f"of the rig's (target +-{100 * TARGET:.0f} %: {met}), without replay "
                  f"{100 * (twin / rig - 1):+.1f} %")
            if m["replay"]["kept"]:
                used_h, twin_h = _held_out(folder / "calibrate", move, seed + TWIN_SEED_OFFSET, a.trials,
                                           a.plan)
                print(f"    held-out trials: as used {100 * (used_h / rig - 1):+.1f} %, without replay "
                      f"{100 * (twin_h / rig - 1):+.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
