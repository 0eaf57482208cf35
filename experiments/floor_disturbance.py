"""Fig. 5: the fine position x_f with both actuators off, in time and as a power spectrum.

Floor vibration enters through the machine frame's support; the lens hangs on its soft wire
suspension (39 Hz) and the control interferometer on the frame sees the lens move relative to
the frame. The paper (Sec. 3.3) reports x_f within about +-130 nm with its major content below
80 Hz; the floor's rms (models/dsa.xml, floor_rms_m) is calibrated to that.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import metrics, paper
from dsa_mj.identify import record_open_loop
from experiments.common import MID_TRAVEL_M, Check, Result, RunContext, main_for, within_rel
from experiments.registry import SUITE, Experiment, Row

EXPERIMENT = SUITE.add(Experiment(
    name="floor_disturbance",
    paper="Fig. 5",
    description="Fine position x_f with both actuators off: floor vibration through the frame",
    blueprint="fig5",
    rows=(Row("open_loop_x_f", "open-loop x_f", "+-130 nm, < 80 Hz"),),
))

RECORD_S = 4.0


def run(ctx: RunContext) -> Result:
    ctx.require_simulation()
    plant = ctx.make_plant()
    duration = RECORD_S if not ctx.smoke else 0.25
    ctx.progress(f"recording {duration:.2f} s with both actuators off")
    with ctx.recorder() as rec:
        x_f = record_open_loop(plant, round(duration * plant.fs), MID_TRAVEL_M, rec)
        x = x_f - x_f.mean()
        f, P = metrics.psd(x, plant.fs, nperseg=min(len(x), 16384))
        rec.log_series("psd", f[1:], P[1:], ("x_f",), x_label="f", x_unit="Hz", y_unit="m^2/Hz")
    pp = metrics.peak_to_peak(x)
    half_range = 0.5 * pp
    fraction = metrics.power_fraction_below(x, plant.fs, paper.OPEN_LOOP_BAND_HZ, nperseg=min(len(x), 16384))
    checks = [
        Check("open_loop_x_f", "x_f half range (+-)", paper.OPEN_LOOP_HALF_RANGE_M, half_range, "m", "20 %",
              within_rel(half_range, paper.OPEN_LOOP_HALF_RANGE_M, 0.20)),
        Check("open_loop_x_f", "power fraction below 80 Hz", "> 0.9 ('major')", fraction, "-", "> 0.9",
              fraction > 0.9),
    ]
    _figure(ctx, x, plant.fs, f, P)
    sim = {
        "x_f_pp_m": pp,
        "x_f_half_range_m": half_range,
        "x_f_rms_m": float(np.std(x)),
        "power_fraction_below_80hz": fraction,
        "record_s": duration,
        "peak_hz": float(f[np.argmax(P)]),
    }
    notes = [] if not ctx.smoke else ["smoke mode: a 0.25 s record, shorter than the paper's"]
    return Result(sim=sim, checks=checks, notes=notes)


def _figure(ctx: RunContext, x: np.ndarray, fs: float, f: np.ndarray, P: np.ndarray) -> None:
    t = np.arange(len(x)) / fs
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6))
    a.plot(t, x * 1e9, "b-", lw=0.6)
    a.set_xlabel("time (s)")
    a.set_ylabel("x_f (nm)")
    a.set_title("Fig. 5: x_f with both actuators off")
    a.grid(alpha=0.3)
    b.loglog(f[1:], P[1:], "b-")
    b.axvline(paper.OPEN_LOOP_BAND_HZ, color="r", ls="--", label="80 Hz")
    b.set_xlabel("frequency (Hz)")
    b.set_ylabel("PSD of x_f (m$^2$/Hz)")
    b.legend()
    b.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig5_floor_disturbance.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main_for("floor_disturbance")
