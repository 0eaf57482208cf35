"""Fidelity vs cost of the physics substep count (why models/dsa.xml uses 2 substeps per tick).

Run: ``python -m benchmarks.bench_fidelity``. For 1, 2, 4, 8 substeps per 50 us tick it prints
the largest deviation of the simulated u_f -> x_f response from the exact sampled-data model
K_af P_f(s) / (1 + s L/R) with the DAC's zero-order hold, up to 2 kHz (magnitude dB, phase deg),
where the ~6 kHz second mode appears, and the cost of one tick of physics (us). The rigs have no
command delay (delay_ticks = 0: d = Ts/2 is not a whole number of steps at 1 substep), so the
figures are the integration's alone.
"""

from __future__ import annotations

import time
from dataclasses import replace

import control as ct
import mujoco
import numpy as np

from dsa_mj.design.params import NominalModel
from dsa_mj.identification.simulated import steady_state_frf
from dsa_mj.params import RigParams
from dsa_mj.sim.plant import Plant, PlantOptions


def fidelity(substeps: int) -> tuple[float, float, float]:
    """(max |dB|, max |deg| of u_f -> x_f against the exact sampled-data model to 2 kHz, the
    second mode's apparent peak in Hz) with ``substeps`` physics steps per tick."""
    rig0 = RigParams.default()
    pm = NominalModel.from_rig(rig0)
    s = ct.tf("s")
    sampled = ct.c2d(pm.K_af / (pm.m_f * s**2 + pm.c * s + pm.k) / (1 + rig0.fine.tau_coil_s * s),
                     rig0.ts_s, "zoh")
    ideal = PlantOptions(floor=False, sensor_noise=False, quantise=False)
    rig = replace(rig0, substeps=substeps, delay_ticks=0.0)  # the integration alone: d = Ts/2 needs 2k steps
    p = Plant(rig, options=ideal)
    f, H = steady_state_frf(p, "u_f", "x_f", np.geomspace(20, 2000, 30), period_s=0.05,
                            amplitude=0.02, settle_periods=10)
    Hd = np.array([sampled(np.exp(2j * np.pi * fi * rig.ts_s)) for fi in f])
    dm = float(np.max(np.abs(20 * np.log10(np.abs(H / Hd)))))
    dp = float(np.max(np.abs(np.degrees(np.angle(H / Hd)))))
    p = Plant(rig, options=ideal)
    fh, Hh = steady_state_frf(p, "u_f", "x_f", np.arange(4000.0, 8000.0, 50.0), period_s=0.02,
                              amplitude=0.02, settle_periods=25)
    peak = float(fh[np.argmax(np.abs(Hh) * fh**2)])
    return dm, dp, peak


def main() -> None:
    rig0 = RigParams.default()
    print("substeps  max|dB|<=2kHz  max|deg|<=2kHz  mode2 peak (Hz)  physics us/tick (mj_step from Python)")
    for sub in (1, 2, 4, 8):
        dm, dp, peak = fidelity(sub)
        p = Plant(replace(rig0, substeps=sub, delay_ticks=0.0))
        m, d = p.model, p.data
        n = 20000
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(m, d, sub)
        cost = (time.perf_counter() - t0) / n * 1e6
        print(f"{sub:8d}  {dm:13.3f}  {dp:14.2f}  {peak:15.0f}  {cost:15.1f}")


if __name__ == "__main__":
    main()
