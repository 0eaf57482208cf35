"""Fig. 5: the fine position x_f with both actuators off, in time and as a power spectrum.

Floor vibration enters through the machine frame's support; the lens hangs on its soft wire
suspension (39 Hz) and the control interferometer on the frame sees the lens move relative to
the frame. The paper (Sec. 3.3) reports x_f within about +-130 nm with its major content below
80 Hz; the floor's rms (models/dsa.xml, floor_rms_m) is calibrated to that.

On a lab rig (``--rig HOST:PORT --arm``, :func:`run_on_rig`): the same record through the rig
interface (the rig armed at 0 V), the first 0.25 s (the lens released into a moving floor) skipped,
plus the floor model and the interferometers' noise that dsa_mj.identification.floor fits.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import paper
from dsa_mj.identification.floor import SETTLE_S, analyse_floor, record_at_rest
from dsa_mj.identification.sequence import Identification
from dsa_mj.identification.simulated import record_open_loop
from dsa_mj.measure import spectra, timedomain
from dsa_mj.units import psd_scale
from experiments.common import MID_TRAVEL_M, Check, Result, RunContext, within_rel
from experiments.on_rig import identification_session, on_rig, rig_note
from experiments.plotting import plot_psd, plot_signal, set_time_axis
from experiments.registry import Experiment, Row

EXPERIMENT = Experiment(
    paper="Fig. 5",
    description="Fine position x_f with both actuators off: floor vibration through the frame",
    blueprint="fig5",
    rows=(Row("open_loop_x_f", "open-loop x_f", "+-130 nm, < 80 Hz"),),
)

RECORD_S = 4.0


def _checks(half_range: float, fraction: float) -> list[Check]:
    return [
        Check("open_loop_x_f", "x_f half range (+-)", paper.OPEN_LOOP_HALF_RANGE_M, half_range, "m", "20 %",
              within_rel(half_range, paper.OPEN_LOOP_HALF_RANGE_M, 0.20)),
        Check("open_loop_x_f", "power fraction below 80 Hz", "> 90 % ('major')", fraction, "-", "> 90 %",
              fraction > 0.9, kind="percent"),
    ]


def run_on_rig(ctx: RunContext) -> Result:
    """Fig. 5 on a lab rig, through its interface (experiments/on_rig.py): both actuators at 0 V (the
    rig armed, so that its amplifiers hold 0 V), x_f and x_c recorded; the floor model and the heads'
    noise fitted (dsa_mj.identification.floor) through the chain of the known model."""
    duration = RECORD_S if not ctx.smoke else 0.25 + SETTLE_S
    known = ctx.design_params
    with identification_session(ctx) as session:
        ctx.progress(f"recording {duration:.2f} s with both actuators at 0 V")
        move = record_at_rest(session, duration, MID_TRAVEL_M)
    fs = session.fs
    ident = Identification(prior=known, m_f_kg=known.fine.m_f_kg, m_c_kg=known.coarse.m_c_kg)
    floor = analyse_floor(move["x_f"], move["x_c"], fs, ident.chain(), known.floor, known.sensor.resolution_m)
    skip = round(SETTLE_S * fs)
    x = move["x_f"][skip:] - move["x_f"][skip:].mean()
    pp = timedomain.peak_to_peak(x)
    checks = _checks(0.5 * pp, floor.x_f_power_below_80hz)
    for c in checks:
        c.note = "on a lab rig: the rig's floor compared with the paper's Fig. 5"
    with ctx.recorder() as rec:
        rec.log_series("psd", floor.f_hz[1:], np.column_stack((floor.psd_f[1:], floor.psd_c[1:])),
                       ("x_f", "x_c"), x_label="f", x_unit="Hz", y_unit="m^2/Hz",
                       y_display=psd_scale("error"))
    if ctx.draws_figures:
        _figure(ctx, x, fs, floor.f_hz, floor.psd_f)
    sim = {
        "x_f_pp_m": pp,
        "x_f_half_range_m": 0.5 * pp,
        "x_f_rms_m": float(np.std(x)),
        "power_fraction_below_80hz": floor.x_f_power_below_80hz,
        "record_s": x.size / fs,
        "peak_hz": float(floor.f_hz[1:][np.argmax(floor.psd_f[1:])]),
        "floor_model": {"rms_m": floor.rms.to_dict(), "mode_hz": floor.mode_hz.to_dict(),
                        "zeta": floor.zeta.to_dict(), "highpass_hz": floor.highpass_hz,
                        "fit_chi2_red": floor.fit_chi2_red},
        "noise_std_m": {"estimate": floor.noise_std.value, "std": floor.noise_std.std,
                        "x_f_head_m": floor.noise_std_f_m, "x_c_head_m": floor.noise_std_c_m},
        "rig_time_s": session.rig_time_s,
    }
    notes = [rig_note(ctx, f"both actuators at 0 V for {duration:g} s at x_c = {MID_TRAVEL_M * 1e3:g} mm, "
                           f"x_f and x_c recorded, the first {SETTLE_S:g} s skipped; the floor model (rms, "
                           "mode, damping) fitted to both heads' PSDs through the known model's "
                           "floor-to-heads chain, the heads' noise from the PSDs above 2 kHz")]
    if ctx.smoke:
        notes.append("smoke mode: a 0.25 s record, shorter than the paper's")
    return Result(sim=sim, checks=checks, notes=notes)


def run(ctx: RunContext) -> Result:
    if on_rig(ctx):
        return run_on_rig(ctx)
    plant = ctx.make_plant()
    duration = RECORD_S if not ctx.smoke else 0.25
    ctx.progress(f"recording {duration:.2f} s with both actuators off")
    with ctx.recorder() as rec:
        x_f = record_open_loop(plant, round(duration * plant.fs), MID_TRAVEL_M, rec)
        x = x_f - x_f.mean()
        f, P = spectra.psd(x, plant.fs, nperseg=min(len(x), 16384))
        rec.log_series("psd", f[1:], P[1:], ("x_f",), x_label="f", x_unit="Hz", y_unit="m^2/Hz",
                       y_display=psd_scale("error"))
    pp = timedomain.peak_to_peak(x)
    half_range = 0.5 * pp
    fraction = spectra.power_fraction_below(x, plant.fs, paper.OPEN_LOOP_BAND_HZ, nperseg=min(len(x), 16384))
    checks = _checks(half_range, fraction)
    if ctx.draws_figures:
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
    plot_signal(a, t, x, "error", "x_f - mean", "b-", lw=0.6)
    set_time_axis(a)
    a.set_title("Fig. 5: x_f with both actuators off")
    plot_psd(b, f[1:], P[1:], "error", "PSD of x_f", "b-")
    b.axvline(paper.OPEN_LOOP_BAND_HZ, color="r", ls="--", label="80 Hz")
    b.legend()
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig5_floor_disturbance.png", dpi=110)
    plt.close(fig)

