"""The whole ``dsa-mj calibrate --rig HOST:PORT --arm`` through the rig emulator in lock-step: the
identification sequence, the fit and the twin check on Tr1 and Tr2. Wall time (target: under 5
minutes for the full plan on this machine) and every estimate's error against the hidden rig.

    python -m benchmarks.bench_calibrate [--seed N] [--plan full|short] [--no-twin] [--out DIR]

The emulated rig differs from the prior (models/dsa.xml) by 10-20 % in every identified parameter;
it is served by ``dsa-mj rig emulate --config OUT/hidden.toml`` in a separate process, and the host
(``dsa-mj calibrate``, run here in-process and timed) does not know it: it talks to it through
hw.driver.UdpRig behind the safety supervisor, armed, exactly as to a lab rig.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dsa_mj.cli import main as cli
from dsa_mj.params import RigParams

PRIOR = RigParams.default()
F = PRIOR.friction
#: the emulated rig: every identified parameter 10-20 % off the prior
RIG = PRIOR.updated({
    "fine": {"k_N_per_m": PRIOR.fine.k_N_per_m * 1.15, "c_N_s_per_m": PRIOR.fine.c_N_s_per_m * 0.85,
             "K_af_N_per_V": PRIOR.fine.K_af_N_per_V * 1.12},
    "coarse": {"K_ac_N_per_V": PRIOR.coarse.K_ac_N_per_V * 0.87,
               "k_presliding_N_per_m": PRIOR.coarse.k_presliding_N_per_m * 1.15},
    "frame": {"k_N_per_m": PRIOR.frame.k_N_per_m * 1.2, "c_N_s_per_m": PRIOR.frame.c_N_s_per_m * 1.3},
    "floor": {"rms_m": PRIOR.floor.rms_m * 1.2, "mode_hz": PRIOR.floor.mode_hz * 1.1},
    "sensor": {"noise_std_m": PRIOR.sensor.noise_std_m * 1.15},
    "friction": {k: getattr(F, k) * 1.15 for k in ("mean_N", "min_N", "max_N", "std_N")},
})


def _truth(path: str) -> float:
    if path == "frame.mode_hz":
        return RIG.frame.mode_hz
    if path == "frame.zeta":
        return RIG.frame.zeta
    obj = RIG
    for part in path.split("."):
        obj = getattr(obj, part, math.nan)
    return float(obj) if isinstance(obj, (int, float)) else math.nan


def _serve(config: Path, seed: int) -> tuple[subprocess.Popen, str]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--config", str(config),
                             "--port", str(port), "--seed", str(seed)], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "listening" not in line:
        raise RuntimeError(f"the emulator did not start: {line!r}")
    return proc, f"127.0.0.1:{port}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_calibrate")
    p.add_argument("--seed", type=int, default=0, help="seed of the emulated rig (the twin's: +100)")
    p.add_argument("--plan", choices=("full", "short"), default="full")
    p.add_argument("--no-twin", action="store_true", help="skip the Tr1/Tr2 twin check")
    p.add_argument("--out", type=Path, default=Path("runs/bench_calibrate"))
    a = p.parse_args(argv)

    a.out.mkdir(parents=True, exist_ok=True)
    hidden = a.out / "hidden.toml"
    hidden.write_text(RIG.to_toml())
    proc, address = _serve(hidden, a.seed)
    try:
        t0 = time.perf_counter()
        code = cli.main(["calibrate", "--rig", address, "--arm", "--plan", a.plan, "--out", str(a.out),
                         "--seed", str(a.seed), "--rig-timeout", "5", *(["--no-twin"] if a.no_twin else [])])
        wall = time.perf_counter() - t0
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    folder = a.out / "calibrate"
    result = json.loads((folder / "result.json").read_text())
    ident = result["sim"]["identification"]
    moves = len(result["records"]["moves"])
    print(f"\ndsa-mj calibrate --plan {a.plan} through the emulator in lock-step: exit {code}, {wall:.1f} s "
          f"wall (target < 300 s) for {result['rig_time_s']:.1f} s of rig time in {moves} moves; "
          f"identification {ident['wall_time_s']:.1f} s wall; status {result['status']}")
    print(f"\n{'estimate':34s} {'value':>12s} {'std':>9s} {'truth':>12s} {'error':>8s}")
    for path, e in result["sim"]["estimates"].items():
        t = _truth(path)
        err = e["estimate"] / t - 1 if t and math.isfinite(t) else math.nan
        std = e["std"] if e["std"] is not None else math.nan
        print(f"{path:34s} {e['estimate']:12.5g} {std:9.2g} {t:12.5g} {100 * err:+7.2f}%")
    fr = ident.get("friction")
    if fr is not None:
        from dsa_mj.sim.plant import Plant

        served = Plant(RIG, seed=a.seed).friction_map
        x = np.asarray(fr["map"]["x_m"])
        truth = np.array([served.breakaway_N(v) for v in x])
        rms = np.sqrt(np.mean((np.asarray(fr["map"]["friction_N"]) - truth) ** 2))
        err = 100 * (fr["mean_N"] / truth.mean() - 1)
        print(f"friction over the mapped {x[0] * 1e3:.1f}-{x[-1] * 1e3:.1f} mm: measured mean "
              f"{fr['mean_N']:.3f} N, truth {truth.mean():.3f} N ({err:+.2f} %); map rms error {rms:.3f} N")
    for row in result["sim"]["twin"]["agreement"]:
        print(f"twin {row['move']} {row['quantity']:24s} rig {row['rig']:.4g} twin {row['twin']:.4g} "
              f"({100 * row['rel_error']:+.1f} %, target +-{100 * row['tolerance']:g} %)")
    return code


if __name__ == "__main__":
    sys.exit(main())
