"""Figs. 7 and 8: the fine loop -- tamed PID (12) on K_af P_f -- designed, sampled and measured.

Design (Sec. 4.2): open-loop crossover and phase margin of C_PID K_af P_f (Fig. 7) and the
sensitivity S = 1/(1 + C_PID K_af P_f) at 40 and 80 Hz (Fig. 8, "simulated"), continuous and
sampled-data (Tustin PID, ZOH plant with the coil lag and the command delay d;
dsa_mj.design.PIDDesign says why).

Measurement (Fig. 8, "measured"): on the simulated rig (MuJoCo plant, floor vibration, sensor
noise and quantisation on), the fine loop closed with the 20 kHz tamed PID and the decoupling
on the Kalman estimates (coarse actuator off, held by its bearings), and a multisine d added to
the measured x_f (an output disturbance). The controller sees y = x_f + d, so y = S d: S is
estimated from the DFTs of whole multisine periods of d and y (dsa_mj.measure.frf.periodic_frf:
every line falls on a bin, so leakage is zero).

The loop the rig closes is not quite the paper's 1/(1 + C K_af P_f): the decoupling acts on
Kalman estimates that respond to x_f, a second feedback path (dsa_mj.design.DecouplingDesign).
The measurement is compared with the paper's bounds and with that implemented loop's model.

On a lab rig (``--rig HOST:PORT --arm``): the design rows are the same (from ``ctx.design_params``:
``--config``); the measurement is the same injection through the rig interface only
(:func:`measure_sensitivity_on_rig`), analysed the same way.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import control as ct
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import design as D
from dsa_mj import paper
from dsa_mj.control.reference import FineOnlyController
from dsa_mj.identification.fine import measure_sensitivity as injection_on_rig
from dsa_mj.measure.excitation import Lines, multisine, tiled
from dsa_mj.measure.frf import noise_floor, periodic_frf
from dsa_mj.record import DB_DISPLAY
from experiments.common import MID_TRAVEL_M, Check, Result, RunContext
from experiments.on_rig import find_record, identification_session, on_rig, rig_note
from experiments.plotting import phase_deg, plot_magnitude_db, plot_phase, set_frequency_axis
from experiments.registry import Experiment, Row

EXPERIMENT = Experiment(
    paper="Figs. 7, 8",
    description="Fine loop: tamed PID crossover, phase margin and sensitivity (designed and measured)",
    blueprint="fig7_8",
    rows=(Row("fine_loop_margins", "fine loop crossover, phase margin", "1 kHz, 48 deg"),
          Row("sensitivity", "sensitivity", "< -60 dB to 40 Hz, < -40 dB to 80 Hz")),
)

# Injection: one period of the multisine (ticks), settling before the first analysed period, and
# the lines. 4000 ticks = 0.2 s -> 5 Hz grid; 40 and 80 Hz are on it.
PERIOD_TICKS = 4000
SETTLE_PERIODS = 1
PERIODS, PERIODS_SMOKE = 8, 2
LINES_HZ = (5.0, 10.0, 20.0, 40.0, 60.0, 80.0, 120.0, 200.0, 300.0, 500.0, 700.0, 1000.0, 1500.0,
            2000.0, 3000.0)
# amplitude of each line: at most this fine motion, and at most this much u_f (model-predicted)
LINE_MAX_X_F_M = 5e-6
LINE_MAX_U_F_V = 0.2
AGREEMENT_DB = 1.0  # measured vs the implemented loop's model, on lines 10x above the noise


def injection_lines(fs: float) -> Lines:
    """LINES_HZ on the FFT grid of one injection period."""
    return Lines.nearest(fs, PERIOD_TICKS, LINES_HZ)


def injection(design: D.Design, periods: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """d[n] (m) for the settling and the analysed periods, and the line amplitudes (m): the multisine
    of dsa_mj/measure/excitation.py with random sine phases (seeded) and amplitudes from the PID loop
    model, faded in over the settling period (a step in y would kick u_f into its limit)."""
    C, P = D.tamed_pid_tf(design.params), D.fine_plant_tf(design.model)
    grid = injection_lines(design.fs)
    f = grid.f_hz
    L = D.freq_response(C * P, f)
    S, T = 1 / (1 + L), L / (1 + L)
    CS = D.freq_response(C, f) * S
    amp = np.minimum(LINE_MAX_X_F_M / np.abs(T), LINE_MAX_U_F_V / np.abs(CS))
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, size=f.size)
    d = multisine(grid, amp, phase - np.pi / 2)  # a sin(w t + phase) = a cos(w t + phase - pi/2)
    return tiled(d, SETTLE_PERIODS + periods), amp


def measure_sensitivity(ctx: RunContext, design: D.Design, periods: int) -> dict[str, np.ndarray]:
    """Closed-loop injection on the MuJoCo plant; S at LINES_HZ (complex) and the time records."""
    plant = ctx.make_plant()  # MuJoCo only here: the design part runs without it
    d, amp = injection(design, periods, ctx.seed)
    n = d.size
    ctrl = FineOnlyController(design)
    x0 = MID_TRAVEL_M
    meas = plant.reset(x_c0=x0)
    ctrl.reset(meas.x_f)
    y = np.empty(n)
    u_f = np.empty(n)
    d_list = d.tolist()
    ctx.progress(f"multisine injection: {n / plant.fs:.2f} s, {len(LINES_HZ)} lines")
    for i in range(n):
        y[i] = yi = meas.x_f + d_list[i]
        u_f[i], u_c = ctrl.step(yi)
        meas = plant.step(u_f[i], u_c)
        if not meas.lock_f or plant.fine_at_end_stop:
            raise RuntimeError(f"fine loop injection failed at tick {i}: lock or end stop")
    plant.check_healthy()
    S, noise = sensitivity_from_injection(d, y, plant.fs)
    return {"S": S, "noise_S": noise, "amp": amp, "t": np.arange(n) * design.ts, "d": d, "y": y, "u_f": u_f}


def measure_sensitivity_on_rig(ctx: RunContext, periods: int) -> dict[str, np.ndarray]:
    """The same injection on a lab rig through its interface (experiments/on_rig.py): the fine loop
    of the design (dsa_mj.identification.fine.measure_sensitivity, its lines LINES_HZ, at most
    LINE_MAX_X_F_M of lens motion and LINE_MAX_U_F_V of u_f each on the design's model), analysed
    as on the simulated rig."""
    with identification_session(ctx) as session:
        ctx.progress(f"multisine injection on the rig: {(periods + 1) * PERIOD_TICKS / session.fs:.2f} s, "
                     f"{len(LINES_HZ)} lines")
        injection_on_rig(session, periods=periods, period=PERIOD_TICKS, line_x_m=LINE_MAX_X_F_M,
                         line_u_V=LINE_MAX_U_F_V, seed=ctx.seed)
        rec = find_record(session, "fine-loop sensitivity")
    d = rec["d_f"]
    y = rec["x_f"] + d
    S, noise = sensitivity_from_injection(d, y, session.fs)
    return {"S": S, "noise_S": noise, "t": np.arange(d.size) / session.fs, "d": d, "y": y, "u_f": rec["u_f"],
            "rig_time_s": session.rig_time_s}


def sensitivity_from_injection(d: np.ndarray, y: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """S = y / d at LINES_HZ from the injected d and the y = x_f + d the controller saw (m per tick,
    the first SETTLE_PERIODS periods skipped; dsa_mj.measure.frf.periodic_frf), and the noise floor
    there (|S| a line would show with no excitation: y's power on the bins between the lines)."""
    grid = injection_lines(fs)
    return periodic_frf(d, y, grid, SETTLE_PERIODS).H, noise_floor(d, y, grid, SETTLE_PERIODS)


def run(ctx: RunContext) -> Result:
    design = ctx.make_design()
    p = design.pid
    sim = {
        "crossover_hz": p.crossover_hz,
        "phase_margin_deg": p.phase_margin_deg,
        "sensitivity_db_40hz": p.sensitivity_db_40hz,
        "sensitivity_db_80hz": p.sensitivity_db_80hz,
        "peak_sensitivity_db": p.peak_sensitivity_db,
        "crossover_sampled_hz": p.crossover_sampled_hz,
        "phase_margin_sampled_deg": p.phase_margin_sampled_deg,
        "phase_margin_sampled_no_coil_deg": p.phase_margin_sampled_no_coil_deg,
        "gain_margin_sampled_db": p.gain_margin_sampled_db,
        "peak_sensitivity_sampled_db": p.peak_sensitivity_sampled_db,
        "sensitivity_sampled_db_40hz": p.sensitivity_sampled_db_40hz,
        "sensitivity_sampled_db_80hz": p.sensitivity_sampled_db_80hz,
        "pid_discrete": {"method": p.method, "prewarp_hz": p.prewarp_hz, "b": p.b, "a": p.a},
    }
    checks = [
        Check("fine_loop_margins", "crossover (designed)", paper.CROSSOVER_HZ, p.crossover_hz, "Hz", "2 %",
              abs(p.crossover_hz / paper.CROSSOVER_HZ - 1) <= 0.02),
        Check("fine_loop_margins", "phase margin (designed)", paper.PHASE_MARGIN_DEG, p.phase_margin_deg,
              "deg", "+-1 deg", abs(p.phase_margin_deg - paper.PHASE_MARGIN_DEG) <= 1.0),
    ]
    for f, bound in paper.SENSITIVITY_DB.items():
        v = getattr(p, f"sensitivity_db_{f:.0f}hz")
        checks.append(Check("sensitivity", f"|S| at {f:.0f} Hz (designed)", f"< {bound:g}", v, "dB", "below",
                            v < bound))

    dc = design.decoupling
    sim.update({
        "decoupling_lpf_hz": dc.lpf_hz,
        "implemented_peak_sensitivity_db": dc.peak_sensitivity_db,
        "implemented_sensitivity_db_40hz": dc.sensitivity_db_40hz,
        "implemented_sensitivity_db_80hz": dc.sensitivity_db_80hz,
        "implemented_peak_sensitivity_unfiltered_db": dc.peak_sensitivity_unfiltered_db,
    })
    periods = PERIODS_SMOKE if ctx.smoke else PERIODS
    rig = on_rig(ctx)
    meas = measure_sensitivity_on_rig(ctx, periods) if rig else measure_sensitivity(ctx, design, periods)
    S_meas = meas["S"]
    S_impl = D.implemented_fine_sensitivity(design.model, design.pid, design.kalman, dc.lpf_hz, design.ts)
    S_design = D.freq_response(S_impl, np.array(LINES_HZ))
    for f, bound in paper.SENSITIVITY_DB.items():
        v = float(20 * np.log10(abs(S_meas[LINES_HZ.index(f)])))
        sim[f"measured_sensitivity_db_{f:.0f}hz"] = v
        checks.append(Check("sensitivity", f"|S| at {f:.0f} Hz (measured on the rig)", f"< {bound:g}", v,
                            "dB", "below", v < bound))
    snr_ok = np.abs(S_meas) > 10 * meas["noise_S"]
    dev = np.abs(20 * np.log10(np.abs(S_meas) / np.abs(S_design)))
    worst = float(np.max(dev[snr_ok])) if snr_ok.any() else math.nan
    checks.append(Check("sensitivity", "measured vs implemented-loop |S| (lines above noise)",
                        "Fig. 8: overlap", worst, "dB", f"<= {AGREEMENT_DB:g} dB",
                        math.isfinite(worst) and worst <= AGREEMENT_DB))
    sim["measured_lines_hz"] = list(LINES_HZ)
    sim["measured_sensitivity_db"] = (20 * np.log10(np.abs(S_meas))).tolist()
    sim["measured_sensitivity_deg"] = np.degrees(np.angle(S_meas)).tolist()
    sim["measured_noise_floor_db"] = (20 * np.log10(meas["noise_S"])).tolist()
    sim["implemented_sensitivity_db_at_lines"] = (20 * np.log10(np.abs(S_design))).tolist()
    sim["measured_vs_design_max_dev_db"] = worst
    sim["injection_max_abs_u_f_V"] = float(np.max(np.abs(meas["u_f"])))
    if rig:
        sim["rig_time_s"] = meas["rig_time_s"]
        for c in checks[-3:]:
            c.note = "on a lab rig: the rig's fine loop, measured; the design rows are the design's own"

    curves = _curves(design, S_impl)
    if ctx.draws_figures:
        _fig7(ctx, curves)
        _fig8(ctx, curves, S_meas, meas["noise_S"])
    with ctx.recorder() as rec:
        f = curves["f"]
        rec.log_series("open_loop_magnitude", f, np.abs(np.column_stack((curves["L"], curves["Ld"]))),
                       ("continuous", "sampled"), x_label="f", x_unit="Hz", y_unit="1", y_display=DB_DISPLAY)
        rec.log_series("open_loop_phase", f, np.column_stack([phase_deg(curves[k]) for k in ("L", "Ld")]),
                       ("continuous", "sampled"), x_label="f", x_unit="Hz", y_unit="deg")
        rec.log_series("sensitivity", f, np.abs(np.column_stack((curves["S"], curves["Sd"], curves["Si"]))),
                       ("designed", "sampled", "implemented"), x_label="f", x_unit="Hz", y_unit="1",
                       y_display=DB_DISPLAY)
        rec.log_series("sensitivity_measured", np.array(LINES_HZ),
                       np.column_stack((np.abs(S_meas), meas["noise_S"])), ("measured", "noise_floor"),
                       x_label="f", x_unit="Hz", y_unit="1", y_display=DB_DISPLAY)
    notes = [
        f"PID discretised by {p.method} prewarped at {p.prewarp_hz:.1f} Hz; the sampled-data margin "
        f"({p.phase_margin_sampled_deg:.1f} deg) is the continuous {p.phase_margin_deg:.1f} deg less the "
        f"DAC hold (Ts/2 delay: {360 * p.crossover_hz * design.ts / 2:.1f} deg), the command delay d = "
        f"{p.delay_s * 1e6:.3g} us "
        f"({p.phase_margin_sampled_no_delay_deg - p.phase_margin_sampled_deg:.1f} deg) "
        f"and the coil lag ({p.phase_margin_sampled_no_coil_deg - p.phase_margin_sampled_deg:.1f} deg); "
        "the paper gives only the continuous design.",
        "Measured S: output multisine injection (y = x_f + d) with the Kalman filter and the decoupling "
        "in the loop, coarse actuator off. The decoupling acts on estimates that respond to x_f, so the "
        f"loop differs from 1/(1 + C K_af P_f): more rejection at low frequency (|S| "
        f"{dc.sensitivity_db_40hz:.1f} dB at 40 Hz) and a peak of {dc.peak_sensitivity_db:.1f} dB; with "
        f"the raw estimates (no {dc.lpf_hz:g} Hz low-pass on the coupling force) "
        + (f"the peak would be {dc.peak_sensitivity_unfiltered_db:.1f} dB."
           if math.isfinite(dc.peak_sensitivity_unfiltered_db) else "the loop would be unstable."),
    ]
    if rig:
        notes.append(rig_note(ctx, "the fine loop of the design (tamed PID, Kalman filter, decoupling; "
                                   "coarse actuator off) holding the lens with a multisine added to the x_f "
                                   "the controller sees, S = P_dy / P_dd"))
    if ctx.smoke:
        notes.append(f"smoke mode: {PERIODS_SMOKE} analysed periods instead of {PERIODS}")
    return Result(sim=sim, checks=checks, notes=notes)


def _curves(design: D.Design, S_impl: ct.StateSpace) -> dict[str, np.ndarray]:
    """Fig. 7's open loops L (continuous design) and Ld (sampled data), Fig. 8's sensitivities 1/(1 + L),
    1/(1 + Ld) and the implemented loop's Si, complex, on the grid f (Hz)."""
    f = np.logspace(0, math.log10(0.49 * design.fs), 800)
    C, P = D.tamed_pid_tf(design.params), D.fine_plant_tf(design.model)
    L = D.freq_response(C * P, f)
    Cd = D.pid_discrete_tf(design.pid, design.ts)
    Pd = D.fine_plant_sampled(design.model, design.ts, design.pid.tau_coil_s, design.delay_s)
    Ld = D.freq_response(Cd * Pd, f)
    return {"f": f, "L": L, "Ld": Ld, "S": 1 / (1 + L), "Sd": 1 / (1 + Ld), "Si": D.freq_response(S_impl, f)}


def _fig7(ctx: RunContext, c: dict[str, np.ndarray]) -> None:
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    plot_magnitude_db(a, c["f"], c["L"], "1", "|L|", "b-", label="C_PID K_af P_f (continuous)")
    plot_magnitude_db(a, c["f"], c["Ld"], "1", "|L|", "r--",
                      label="sampled-data (Tustin PID, ZOH, delay d, coil lag)")
    a.axhline(0, color="k", lw=0.5)
    a.legend(fontsize=8)
    a.set_title("Fig. 7: open loop of the fine actuation")
    plot_phase(b, c["f"], phase_deg(c["L"]), "phase of L", "b-")
    plot_phase(b, c["f"], phase_deg(c["Ld"]), "phase of L", "r--")
    b.axhline(-180, color="k", lw=0.5)
    b.set_ylim(-360, 0)
    set_frequency_axis(b)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig7_open_loop.png", dpi=120)
    plt.close(fig)


def _fig8(ctx: RunContext, c: dict[str, np.ndarray], S_meas: np.ndarray, noise: np.ndarray) -> None:
    fig, a = plt.subplots(figsize=(7, 4.5))
    plot_magnitude_db(a, c["f"], c["S"], "1", "|S|", "r--", label="simulated (continuous design)")
    plot_magnitude_db(a, c["f"], c["Sd"], "1", "|S|", "m:", label="sampled-data PID loop")
    plot_magnitude_db(a, c["f"], c["Si"], "1", "|S|", "g-", lw=0.8,
                      label="implemented loop (PID + Kalman decoupling)")
    where = "the lab rig" if on_rig(ctx) else "the simulated rig"
    plot_magnitude_db(a, LINES_HZ, S_meas, "1", "|S|", "bo-", ms=4, label=f"measured on {where}")
    plot_magnitude_db(a, LINES_HZ, noise, "1", "|S|", "k.", ms=3, label="measurement noise floor")
    for f, bound in paper.SENSITIVITY_DB.items():
        a.plot([c["f"][0], f], [bound, bound], color="0.6", lw=0.8)
    set_frequency_axis(a)
    a.set_title("Fig. 8: sensitivity of the fine actuation")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig8_sensitivity.png", dpi=120)
    plt.close(fig)

