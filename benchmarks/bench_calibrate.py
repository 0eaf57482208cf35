"""The full identification sequence through the rig emulator in lock-step, the calibration, and the
twin check on Tr1 and Tr2: wall time (target < 5 minutes) and every estimate's error.

    python -m benchmarks.bench_calibrate [--seed N] [--plan full|short] [--no-twin] [--out DIR]

The emulated rig differs from the prior (models/dsa.xml) by 10-20 % in every identified parameter
(the host does not know it); the host talks to it through hw.driver.UdpRig behind the safety
supervisor, armed, exactly as to a lab rig. The emulator serves the MuJoCo plant in a thread of
this process (lock-step: every tick waits for its command).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from dsa_mj.calibrate import calibrate
from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
from dsa_mj.params import RigParams
from dsa_mj.trajectory import tr1, tr2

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_calibrate")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plan", choices=("full", "short"), default="full")
    p.add_argument("--no-twin", action="store_true", help="skip the Tr1/Tr2 twin check")
    p.add_argument("--out", type=Path, default=Path("runs/bench_calibrate"))
    a = p.parse_args(argv)

    from dsa_mj.plant import Plant
    from hw.driver import UdpRig
    from hw.emulator import Emulator
    from hw.safety import SupervisedRig

    plan = IdentificationPlan.full() if a.plan == "full" else IdentificationPlan.short()
    served = Plant(RIG, seed=a.seed)
    t0 = time.perf_counter()
    with Emulator(served) as em:
        rig = SupervisedRig(UdpRig(*em.address, params=PRIOR, allow_arm=True, timeout_s=5.0))
        def progress(m: str) -> None:
            print(f"  [{time.perf_counter() - t0:6.1f} s] {m}", file=sys.stderr)

        ident = identify_rig(rig, PRIOR, plan, arm=True, progress=progress)
        t_ident = time.perf_counter() - t0
        cal = calibrate(ident)
        toml = cal.write(a.out, f"benchmarks/bench_calibrate.py: emulated rig, seed {a.seed}, plan {a.plan}")
        t_cal = time.perf_counter() - t0
        checks = []
        if not a.no_twin and ident.completed:
            from dsa_mj.twin import twin_check

            for make in (tr1, tr2):
                traj = make(0.5)
                rig = SupervisedRig(UdpRig(*em.address, params=cal.params, allow_arm=True, timeout_s=5.0))
                # the twin's own random draws (floor, noise, friction map) are not the rig's
                checks.append(twin_check(rig, cal.params, traj, traj.t_end_s + 1.0, a.out, seed=a.seed + 100,
                                         arm=True))
        t_all = time.perf_counter() - t0
    print(f"wrote {toml} and the friction map it names")
    print(f"identification ({a.plan} plan) through the emulator in lock-step: {t_ident:.1f} s wall for "
          f"{ident.rig_time_s:.1f} s of rig time ({len(ident.records)} moves); stopped: {ident.stopped}")
    print(f"calibration {t_cal - t_ident:.2f} s; twin check {t_all - t_cal:.1f} s; total {t_all:.1f} s "
          f"(target < 300 s)")
    print(f"\n{'estimate':34s} {'value':>12s} {'std':>9s} {'truth':>12s} {'error':>8s}")
    for path, e in cal.estimates.items():
        t = _truth(path)
        err = e["estimate"] / t - 1 if t and math.isfinite(t) else math.nan
        print(f"{path:34s} {e['estimate']:12.5g} {e['std']:9.2g} {t:12.5g} {100 * err:+7.2f}%")
    if ident.friction is not None:
        truth = [served.friction_map.breakaway_N(x) for x in ident.friction.x_m]
        print(f"friction map over the measured stretch (truth): mean {sum(truth) / len(truth):.3f} N")
    for c in checks:
        print(f"\n{c.name}: rig | twin | twin + replayed unexplained force")
        for name, r, t, rp in c.table_rows()[:-1]:
            scale, unit = (1e9, "nm") if name.endswith("_m") else (1e3, "ms")
            if name == "max_abs_rel_m":
                scale, unit = 1e6, "um"
            print(f"  {name:26s} {r * scale:10.2f} {t * scale:10.2f} {rp * scale:10.2f} {unit}")
        u = c.unexplained
        print(f"  rms of r - x_f, rig less twin: {u.de_rms_m * 1e9:.2f} nm "
              f"({u.below_band_rms_m * 1e9:.2f} nm "
              f"below {u.band_hz[0]:g} Hz, {u.in_band_rms_m * 1e9:.2f} nm in the band); the twin's own "
              f"seed-to-seed difference: {u.noise_rms_m * 1e9:.2f} nm; rig less twin with the replay: "
              f"{c.replay_rms_m * 1e9:.2f} nm")
        print(f"  replay file: {c.file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
