"""Fig. 4 and Table 1: the four frequency responses of the simulated rig and the fitted model.

Measured as a network analyser would, on the full rig (floor vibration, friction, 1.25 nm
interferometers, 16-bit DACs), from the quantised measurements only:

* u_f -> x_f, x_c (Fig. 4(a)(b)): carriage at rest (held by its bearing friction), periodic
  multisines on u_f, in two bands: 0.25 V peak from 5 Hz to 1.2 kHz (around the 39 Hz suspension
  resonance) and 9 V peak from 1 kHz to 9.5 kHz (the response falls as 1/f^2 and must stay above
  the 1.25 nm quantisation). Response by whole-period DFTs (no leakage), averaged over periods.
* u_c -> x_c, x_f (Fig. 4(c)(d)): the carriage must slide, or its bearings' pre-sliding
  stiffness would be measured instead of its mass. So a slow PD loop on the evaluation
  interferometer drives it at constant speed along the rail while a multisine (amplitude rising
  with frequency: constant velocity per line, so the velocity never reverses) is added to u_c.
  Friction then stays in the Coulomb regime, and the closed-loop data are unbiased by the loop
  with the indirect estimate H = S_ey / S_eu.

Fits, like the paper's (Sec. 3.2): K_af, k, c of (2)/(4) to u_f -> x_f up to 2 kHz with m_f known
(the DAC hold Ts/2, the command delay d and the coil lag L/R of Sec. 2 removed as a known delay
first), and K_ac of (7) to the mass line 8-60 Hz with m_c known. The ~240 Hz and ~6 kHz modes
are located as peaks of |H| (2 pi f)^2.

What is taken as known (m_f, m_c, K_ac for the identification loop and its excitation, the coil
lag) is the model the controllers are designed from (``ctx.design_params``; the rig's own values
unless ``--design-config`` says otherwise); the rig measured is ``ctx.params``.

**On a lab rig** (``--rig HOST:PORT --arm``, :func:`run_on_rig`): the open-loop fine sweep above is
impossible there (the lens drifts with the floor on its 42 N/m suspension), so the rig path uses
the identification moves of dsa_mj.identification through the rig interface only: u_f -> x_f with
the lens held by the fine loop (10 Hz-2 kHz), u_c -> x_c sliding and at rest, and their fits with
standard errors; u_c -> x_f and the ~6 kHz mode are not measured there (their entries say so).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import paper
from dsa_mj.design.params import NominalModel
from dsa_mj.identification.coarse import CoarsePlan, identify_coarse
from dsa_mj.identification.fine import FinePlan, identify_fine
from dsa_mj.measure.excitation import Lines, multisine
from dsa_mj.measure.fit import fit_mass_line, fit_second_order_fine, resonance_frequency
from dsa_mj.measure.frf import periodic_frf
from dsa_mj.record import DB_DISPLAY
from dsa_mj.sim.plant import Plant
from experiments.common import MID_TRAVEL_M, Check, Result, RunContext, within_rel
from experiments.on_rig import find_record, identification_session, not_evaluated, on_rig, rig_note
from experiments.plotting import phase_deg, plot_magnitude_db, plot_phase, set_frequency_axis
from experiments.registry import Experiment, Row

EXPERIMENT = Experiment(
    paper="Fig. 4, Table 1",
    description="Frequency responses u_f, u_c -> x_f, x_c measured on the simulated rig; model fit",
    blueprint="fig4",
    rows=(Row("frf_fit", "FRF fit", "Table 1; 240 Hz and ~6 kHz modes"),),
)

#: the SI unit of each fitted parameter of Table 1 (the key names end in it)
FIT_UNITS = {"k_N_per_m": "N/m", "c_N_s_per_m": "N s/m", "K_af_N_per_V": "N/V", "K_ac_N_per_V": "N/V"}


def fine_band(plant: Plant, n: int, f_lo: float, f_hi: float, peak_V: float, periods: int,
              lines_per_octave: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """u_f multisine with the carriage at rest; returns (f, H_xf, H_xc) from the measurements."""
    lines = Lines.band(plant.fs, n, f_lo, f_hi, lines_per_octave)
    u = multisine(lines, peak=peak_V)
    y = plant.reset(x_c0=MID_TRAVEL_M)
    skip = 2
    total = (skip + periods) * n
    uu = np.tile(u, skip + periods)
    x_f = np.empty(total)
    x_c = np.empty(total)
    for i in range(total):
        x_f[i], x_c[i] = y.x_f, y.x_c  # y[i], sampled before u[i] is applied
        y = plant.step(uu[i], 0.0)
    return lines.f_hz, periodic_frf(uu, x_f, lines, skip).H, periodic_frf(uu, x_c, lines, skip).H


def coarse_sweep(plant: Plant, model: NominalModel, n: int, periods: int, speed_m_per_s: float,
                 v_line_m_per_s: float, f_min_N: float,
                 f_max_N: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """u_c multisine on a carriage driven at constant speed; returns (f, H_xc, H_xf, coherence).

    model: the known m_c (kg) and K_ac (N/V) that set the identification loop and the excitation.
    """
    fs = plant.fs
    m_c, K_ac = model.m_c, model.K_ac
    # log-spaced lines, plus every grid line around the ~240 Hz mode to resolve its peak
    lines = Lines.nearest(fs, n, np.concatenate((np.geomspace(8, 1000, 60), np.arange(150.0, 400.0, fs / n))))
    # a constant velocity amplitude per line, F = m_c (2 pi f) v_line, kept within
    # [f_min_N, f_max_N]: above the friction's fluctuation at low frequency, below the force limit
    amps = np.clip(m_c * 2 * np.pi * lines.f_hz * v_line_m_per_s, f_min_N, f_max_N) / K_ac
    e = multisine(lines, amps)
    # identification loop: PD on the evaluation interferometer, ~8 Hz, tracking a ramp
    w = 2 * np.pi * 8.0
    kp, kd = m_c * w**2 / K_ac, 2 * 0.7 * w * m_c / K_ac
    x0 = 0.0
    y = plant.reset(x_c0=x0)
    skip = 2
    total = (skip + periods) * n
    x_c = np.empty(total)
    x_f = np.empty(total)
    u_c = np.empty(total)
    ex = np.tile(e, skip + periods)
    ramp = x0 + speed_m_per_s * np.arange(total) / fs
    prev = y.x_c
    for i in range(total):
        err = ramp[i] - y.x_c
        v = (y.x_c - prev) * fs
        prev = y.x_c
        u = kp * err - kd * (v - speed_m_per_s) + ex[i]
        x_c[i], x_f[i], u_c[i] = y.x_c, y.x_f, u
        y = plant.step(0.0, u)
    # remove the known ramp: what is left is stationary, and the excitation lines are periodic
    H_c = periodic_frf(u_c, x_c - ramp, lines, skip)
    H_f = periodic_frf(u_c, x_f - ramp, lines, skip)
    return lines.f_hz, H_c.H, H_f.H, H_c.coherence


def run(ctx: RunContext) -> Result:
    if on_rig(ctx):
        return run_on_rig(ctx)
    known = ctx.design_params  # what the experimenter takes as known
    model = NominalModel.from_rig(known)
    plant = ctx.make_plant()
    fs = plant.fs
    smoke = ctx.smoke
    n = 4000 if not smoke else 2000  # 5 Hz (10 Hz in smoke mode) frequency grid

    ctx.progress("u_f -> x_f, low band")
    fl, Hl, Hcl = fine_band(plant, n, 5.0, 1200.0, 0.25, periods=4 if not smoke else 2, lines_per_octave=10)
    ctx.progress("u_f -> x_f, high band")
    fh, Hh, Hch = fine_band(plant, n, 1000.0, 9500.0, 9.0, periods=20 if not smoke else 4,
                            lines_per_octave=12)
    keep = fh > fl[-1]
    f_fine = np.concatenate((fl, fh[keep]))
    H_ff = np.concatenate((Hl, Hh[keep]))
    H_fc = np.concatenate((Hcl, Hch[keep]))

    ctx.progress("u_c -> x_c, x_f on a carriage moving at constant speed")
    f_coarse, H_cc, H_cf, coh = coarse_sweep(plant, model, n, periods=12 if not smoke else 3,
                                             speed_m_per_s=0.03, v_line_m_per_s=1.0e-3,
                                             f_min_N=4.0, f_max_N=10.0)

    # -- fits (Sec. 3.2) --------------------------------------------------------------------
    # DAC hold + the command delay d (the timing contract) + coil lag L/R: known, removed first
    hold = 0.5 / fs + known.delay_s
    delay = hold + known.fine.tau_coil_s
    k, c, K_af = fit_second_order_fine(f_fine, H_ff, model.m_f, delay_s=delay, f_range=(5.0, 2000.0))
    K_ac = fit_mass_line(f_coarse, H_cc, model.m_c, delay_s=hold, f_range=(8.0, 60.0), weights=coh)
    w_c = 2 * np.pi * f_coarse
    coarse_mode = resonance_frequency(f_coarse, np.abs(H_cc) * w_c**2, 150.0, 400.0)
    w_f = 2 * np.pi * f_fine
    fine_mode2 = resonance_frequency(f_fine, np.abs(H_ff) * w_f**2, 4000.0, 9500.0)
    fit = {"k_N_per_m": k, "c_N_s_per_m": c, "K_af_N_per_V": K_af, "K_ac_N_per_V": K_ac}

    table1 = paper.TABLE1
    checks = _checks(fit, coarse_mode, fine_mode2)
    notes = ["The u_c -> x_c response is measured while the carriage slides at 30 mm/s: at rest the "
             "bearings' elastic pre-rolling contact (a ~50 Hz spring-mass) would be measured instead."]
    if smoke:
        notes.append("smoke mode: fewer periods and a coarser grid; numbers are indicative only")

    if ctx.draws_figures:
        _figure(ctx, model, f_fine, H_ff, H_fc, f_coarse, H_cc, H_cf, fit)
    with ctx.recorder() as rec:
        for name, f, H in (("frf_uf_xf", f_fine, H_ff), ("frf_uf_xc", f_fine, H_fc),
                           ("frf_uc_xf", f_coarse, H_cf), ("frf_uc_xc", f_coarse, H_cc)):
            log_frf(rec, name, f, H)
    sim = {
        "fit": fit,
        "fit_error_rel": {name: fit[name] / table1[name] - 1 for name in table1},
        "coarse_mode_hz": coarse_mode,
        "fine_mode2_hz": fine_mode2,
        "max_u_f_to_x_c_m_per_V": float(np.max(np.abs(H_fc[f_fine < 2000]))),
    }
    return Result(sim=sim, checks=checks, notes=notes)


def log_frf(rec, name: str, f: np.ndarray, H: np.ndarray) -> None:
    """One FRF (f in Hz, H in m/V) as two series of one unit each, as Fig. 4 shows it: NAME_magnitude
    (|H| in m/V, shown in dB re 1 m/V) and NAME_phase (deg, unwrapped as the figure draws it)."""
    rec.log_series(f"{name}_magnitude", f, np.abs(H), ("measured",), x_label="f", x_unit="Hz", y_unit="m/V",
                   y_display=DB_DISPLAY)
    rec.log_series(f"{name}_phase", f, phase_deg(H), ("measured",), x_label="f", x_unit="Hz", y_unit="deg")


def _checks(fit: dict[str, float], coarse_mode: float, fine_mode2: float | None) -> list[Check]:
    table1 = paper.TABLE1
    checks = [
        Check("frf_fit", f"fit {name.split('_N')[0]} (Table 1)", table1[name], fit[name], FIT_UNITS[name],
              "5 %", within_rel(fit[name], table1[name], 0.05))
        for name in table1
    ]
    checks.append(Check("frf_fit", "coarse mode in u_c -> x_c", paper.COARSE_MODE_HZ, coarse_mode, "Hz",
                        "5 %", within_rel(coarse_mode, paper.COARSE_MODE_HZ, 0.05)))
    checks.append(Check("frf_fit", "fine second mode in u_f -> x_f", paper.FINE_MODE2_HZ, fine_mode2, "Hz",
                        "10 %", fine_mode2 is not None and within_rel(fine_mode2, paper.FINE_MODE2_HZ, 0.10)))
    return checks


def run_on_rig(ctx: RunContext) -> Result:
    """Fig. 4 and Table 1 on a lab rig, through its interface (experiments/on_rig.py): u_f -> x_f (and
    x_c) with the lens held by the fine loop, u_c -> x_c while sliding and at rest; the fits of
    dsa_mj.identification (m_f, m_c given), each with its standard error."""
    known = ctx.design_params
    model = NominalModel.from_rig(known)
    smoke = ctx.smoke
    fine_plan = FinePlan(periods=2) if smoke else FinePlan()
    coarse_plan = CoarsePlan(periods=2, rest_periods=2) if smoke else CoarsePlan()
    with identification_session(ctx) as session:
        fine = identify_fine(session, fine_plan, m_f_kg=model.m_f)
        coarse = identify_coarse(session, coarse_plan, m_c_kg=model.m_c)
        hold = find_record(session, "fine FRF")
    fs, n = session.fs, fine_plan.period
    H_fc = periodic_frf(hold["u_f"], hold["x_c"], Lines.nearest(fs, n, fine.f_hz)).H
    ests = {"k_N_per_m": fine.k, "c_N_s_per_m": fine.c, "K_af_N_per_V": fine.K_af,
            "K_ac_N_per_V": coarse.K_ac}
    fit = {name: e.value for name, e in ests.items()}
    coarse_mode = coarse.mode_hz.value
    checks = _checks(fit, coarse_mode, None)
    for c in checks[:-1]:
        c.note = "on a lab rig: the rig compared with the paper's Table 1 (not the identification's accuracy)"
    not_evaluated(checks[-1], f"not measured on a lab rig: the closed-loop u_f -> x_f stops at "
                              f"{fine_plan.band_hz[1]:g} Hz, below the ~6 kHz mode")
    f_c, H_cc = coarse.sliding.f_hz, coarse.sliding.H
    if ctx.draws_figures:
        _figure(ctx, model, fine.f_hz, fine.H, H_fc, f_c, H_cc, None, fit)
    with ctx.recorder() as rec:
        series = [("frf_uf_xf", fine.f_hz, fine.H), ("frf_uf_xc", fine.f_hz, H_fc), ("frf_uc_xc", f_c, H_cc)]
        if coarse.rest is not None:
            series.append(("frf_uc_xc_rest", coarse.rest.f_hz, coarse.rest.H))
        for name, f, H in series:
            log_frf(rec, name, f, H)
    sim = {
        "fit": fit,
        "fit_std": {name: e.std for name, e in ests.items()},
        "fit_error_rel": {name: fit[name] / paper.TABLE1[name] - 1 for name in paper.TABLE1},
        "coarse_mode_hz": coarse_mode,
        "coarse_mode_zeta": coarse.zeta.value,
        "frame_modal_mass_kg": coarse.frame_mass.value,
        "fine_mode2_hz": None,
        "max_u_f_to_x_c_m_per_V": float(np.max(np.abs(H_fc[fine.f_hz < 2000]))),
        "fit_chi2_red": {"fine": fine.fit.chi2_red, "coarse": coarse.fit.chi2_red},
        "rig_delay_s": {"fine": fine.fit.values["delay"], "coarse": coarse.value("delay")},
        "known": {"m_f_kg": model.m_f, "m_c_kg": model.m_c, "tau_coil_s": known.fine.tau_coil_s},
        "rig_time_s": session.rig_time_s,
    }
    notes = [rig_note(ctx, f"u_f -> x_f, x_c with the lens held by the fine loop and a multisine added to "
                           f"u_f ({fine_plan.band_hz[0]:g}-{fine_plan.band_hz[1]:g} Hz, H = S_ex / S_eu); "
                           f"u_c -> x_c with the carriage sliding at {coarse_plan.speed_m_per_s * 1e3:g} "
                           "mm/s under a PID on x_c, and at rest on its bearings; u_c -> x_f not measured. "
                           "Fits: k, c, K_af of (2)/(4) with m_f given and the coil lag in the model; "
                           "K_ac, the frame mode and the bearings' contact jointly, with m_c given")]
    if smoke:
        notes.append("smoke mode: fewer periods; numbers are indicative only")
    return Result(sim=sim, checks=checks, notes=notes)


def _figure(ctx, model, f_fine, H_ff, H_fc, f_coarse, H_cc, H_cf, fit) -> None:
    s_f = 2j * np.pi * f_fine
    s_c = 2j * np.pi * f_coarse
    Pf = 1 / (model.m_f * s_f**2 + fit["c_N_s_per_m"] * s_f + fit["k_N_per_m"])
    Pf_c = 1 / (model.m_f * s_c**2 + fit["c_N_s_per_m"] * s_c + fit["k_N_per_m"])
    Pc = 1 / (model.m_c * s_c**2)
    Pd = fit["c_N_s_per_m"] * s_c + fit["k_N_per_m"]
    models = {
        "(a) u_f -> x_f": (f_fine, H_ff, fit["K_af_N_per_V"] * Pf),
        "(b) u_f -> x_c": (f_fine, H_fc, None),  # (7): no path in the simplified model
        "(c) u_c -> x_f": (f_coarse, H_cf, Pf_c * Pd * fit["K_ac_N_per_V"] * Pc),  # (2) with (7)
        "(d) u_c -> x_c": (f_coarse, H_cc, fit["K_ac_N_per_V"] * Pc),
    }
    fig, axes = plt.subplots(2, 4, figsize=(16, 6), sharex="col")
    for col, (title, (f, H, M)) in enumerate(models.items()):
        ax_m, ax_p = axes[0, col], axes[1, col]
        if H is None:  # on a lab rig, u_c -> x_f is not measured
            ax_m.set_title(f"{title}: not measured")
            continue
        where = "lab rig" if on_rig(ctx) else "simulated rig"
        plot_magnitude_db(ax_m, f, H, "m/V", "magnitude", "b-", label=where)
        plot_phase(ax_p, f, phase_deg(H), "phase", "b-")
        if M is not None:
            plot_magnitude_db(ax_m, f, M, "m/V", "magnitude", "r--", label="fitted model")
            plot_phase(ax_p, f, phase_deg(M), "phase", "r--")
        ax_m.set_title(title)
        set_frequency_axis(ax_p)
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig4_frequency_response.png", dpi=110)
    plt.close(fig)

