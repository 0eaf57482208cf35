"""Figs. 10 and 11: the sliding mode controller of the coarse actuator (Sec. 4.3).

Fig. 10: the response from the coarse reference r_c to x_c in the sliding mode, i.e. the
dynamics (21) restricted to the surface (22), against the complementary sensitivity of the
lead-lag benchmark (Sec. 4.5); the shaping filter G_ffc (Sec. 4.4) that inverts it is shown too.
Fig. 11: the switching control (24) before and after its relay is smoothed by the sigmoid.
The design quantities (poles, the bound (26), k_sw1, k_sw2) come from dsa_mj.design; this
experiment needs no simulation.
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
from dsa_mj.record import DB_DISPLAY
from experiments.common import Check, Result, RunContext, within_rel
from experiments.plotting import phase_deg, plot_magnitude_db, plot_phase, set_frequency_axis
from experiments.registry import Experiment

EXPERIMENT = Experiment(
    paper="Figs. 10, 11",
    description="Sliding mode control: sliding dynamics vs the lead-lag benchmark, smoothed switching law",
    blueprint="fig10_11",
    rows=(),  # docs/design.md §6 holds no line for Figs. 10 and 11: the checks are in result.json only
)

ATTENUATION_BAND_HZ = (10.0, 20.0)  # what "around 15 Hz" is taken to mean
SIMILAR_TO_LEADLAG = 0.2  # Fig. 10: 0 dB frequencies of the two responses within 20 %


def _unity_gain_hz(sys: ct.LTI, f: np.ndarray) -> float:
    """First frequency above the peak where |sys| falls below 1 (where attenuation starts), Hz."""
    mag = np.abs(D.freq_response(sys, f))
    i = int(np.argmax(mag))
    below = np.nonzero(mag[i:] < 1.0)[0]
    return float(f[i + below[0]]) if below.size else math.nan


def run(ctx: RunContext) -> Result:
    design = ctx.make_design()
    smc, ll, g = design.smc, design.leadlag, design.gffc
    f = np.logspace(-1, 2.5, 1200)
    T_s = ct.tf([1.0], list(smc.sliding_den[::-1]))  # r_c -> x_c on sigma = 0, (21)
    T_ll = D.leadlag_complementary_sensitivity(design.model, ll)
    G = ct.tf(list(g.num_s), list(g.den_s))
    H_s, H_ll, H_sg = (D.freq_response(s, f) for s in (T_s, T_ll, T_s * G))
    ll_unity = _unity_gain_hz(T_ll, f)
    max_real = max(re for re, _ in smc.poles_hz)
    sigma = np.linspace(-4, 4, 801) * smc.boundary_layer
    u_relay = D.switching_control(sigma, smc.k_sw1_V, smc.k_sw2)
    u_smooth = D.switching_control(sigma, smc.k_sw1_V, smc.k_sw2, smc.eps)
    # (25) outside the layer, with the worst friction of either sign: max of sigma sigma' (must be < 0)
    out = np.abs(sigma) > smc.boundary_layer * (1 + 1e-3)
    s_out, u_out = sigma[out], u_smooth[out]
    worst_25 = float(max(np.max(s_out * (smc.SB_au * u_out + sgn * smc.SB_ad * smc.d_c_max_N))
                         for sgn in (-1.0, 1.0)))

    sim = {
        "poles_hz": [list(p) for p in smc.poles_hz],
        "pole_max_real_hz": max_real,
        "pole_natural_hz": [math.hypot(re, im) for re, im in smc.poles_hz],
        "pole_damping": [-re / math.hypot(re, im) for re, im in smc.poles_hz],
        "k_sw_bound_V": smc.bound_V,
        "k_sw1_V": smc.k_sw1_V,
        "k_sw2": smc.k_sw2,
        "sigmoid_eps": smc.eps,
        "boundary_layer": smc.boundary_layer,
        "layer_bandwidth_hz": smc.layer_bandwidth_hz,
        "d_c_max_N": smc.d_c_max_N,
        "S": list(smc.S),
        "sliding_peak_db": smc.peak_db,
        "sliding_peak_hz": smc.peak_hz,
        "sliding_unity_gain_hz": smc.unity_gain_hz,
        "sliding_bandwidth_hz": smc.bandwidth_hz,
        "leadlag_unity_gain_hz": ll_unity,
        "leadlag_crossover_hz": ll.crossover_hz,
        "leadlag_phase_margin_deg": ll.phase_margin_deg,
        "gffc_max_error_to_15hz": g.max_error_to_band,
        "gffc_max_error_db_to_15hz": g.max_error_db_to_band,
        "gffc_max_phase_deg_to_15hz": g.max_phase_deg_to_band,
    }
    checks = [
        Check(None, "switching bound |(S B_au)^-1 S B_ad| d_c_max (26)", paper.SWITCHING_BOUND_V, smc.bound_V,
              "V", "1 %", within_rel(smc.bound_V, paper.SWITCHING_BOUND_V, 0.01)),
        Check(None, "(25) sigma sigma' outside the boundary layer, |d_c| <= d_c_max", "< 0", worst_25, "1/s",
              "< 0", worst_25 < 0.0),
        Check(None, "sliding poles (21): largest real part", f"< {paper.SLIDING_POLE_REAL_HZ:g}", max_real,
              "Hz", "below", max_real < paper.SLIDING_POLE_REAL_HZ,
              note="the paper states the region for its Riccati step, before S was tuned by hand; "
                   "its final S (22) puts the slow pair at -8.8 Hz (-8.7 to -8.9 Hz over the rounding "
                   "of S's printed digits)"),
        Check(None, "sliding r_c -> x_c starts to attenuate (|T| < 1 after its peak)",
              paper.SLIDING_ATTENUATION_HZ, smc.unity_gain_hz, "Hz",
              f"{ATTENUATION_BAND_HZ[0]:g}-{ATTENUATION_BAND_HZ[1]:g} Hz",
              ATTENUATION_BAND_HZ[0] <= smc.unity_gain_hz <= ATTENUATION_BAND_HZ[1]),
        Check(None, "sliding response vs lead-lag T (Fig. 10): 0 dB frequency", ll_unity, smc.unity_gain_hz,
              "Hz", f"{SIMILAR_TO_LEADLAG:.0%}", within_rel(smc.unity_gain_hz, ll_unity, SIMILAR_TO_LEADLAG)),
    ]
    if ctx.draws_figures:
        _fig10(ctx, f, H_s, H_ll, H_sg, smc, ll)
        _fig11(ctx, sigma, u_relay, u_smooth, smc)
    with ctx.recorder() as rec:
        responses = ("sliding", "leadlag_T", "sliding_times_gffc")
        rec.log_series("sliding_response_magnitude", f, np.abs(np.column_stack((H_s, H_ll, H_sg))), responses,
                       x_label="f", x_unit="Hz", y_unit="1", y_display=DB_DISPLAY)
        phases = np.column_stack([phase_deg(H) for H in (H_s, H_ll, H_sg)])
        rec.log_series("sliding_response_phase", f, phases, responses, x_label="f", x_unit="Hz", y_unit="deg")
        rec.log_series("switching", sigma, np.column_stack((u_relay, u_smooth)), ("relay", "smoothed"),
                       x_label="sigma", x_unit="-", y_unit="V")
    dp = design.params
    notes = [
        f"k_sw1 = {dp.smc_switch_margin:g} x the bound (26); the sigmoid sigma/(|sigma| + eps) and k_sw2 "
        f"set sigma's decay to {smc.layer_bandwidth_hz:g} Hz inside the boundary layer (|sigma| < "
        f"{smc.boundary_layer:.3g}) and {dp.smc_reaching_hz:g} Hz far from it; the paper tuned these on "
        "the rig and gives no numbers.",
        f"G_ffc = N(s)/(1 + s/(2 pi {g.pole_hz:g} Hz))^{g.order} with N the truncated inverse of the "
        f"sliding dynamics: |1 - T G_ffc| <= {g.max_error_to_band:.3f} up to {g.band_hz:g} Hz "
        f"({g.max_error_db_to_band:.2f} dB, {g.max_phase_deg_to_band:.1f} deg).",
    ]
    return Result(sim=sim, checks=checks, notes=notes)


def _fig10(ctx, f, H_s, H_ll, H_sg, smc, ll) -> None:
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    plot_magnitude_db(a, f, H_s, "1", "|T|", "b-", label="r_c -> x_c in the sliding mode (21)")
    plot_magnitude_db(a, f, H_ll, "1", "|T|", "r--", label=f"lead-lag T ({ll.crossover_hz:.0f} Hz crossover)")
    plot_magnitude_db(a, f, H_sg, "1", "|T|", "g:", label="sliding mode x G_ffc")
    a.axvline(paper.SLIDING_ATTENUATION_HZ, color="0.6", lw=0.8)
    a.set_ylim(-60, 10)
    a.legend(fontsize=8)
    a.set_title("Fig. 10: coarse actuation r_c -> x_c")
    plot_phase(b, f, phase_deg(H_s), "phase of T", "b-")
    plot_phase(b, f, phase_deg(H_ll), "phase of T", "r--")
    plot_phase(b, f, phase_deg(H_sg), "phase of T", "g:")
    set_frequency_axis(b)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig10_sliding_response.png", dpi=120)
    plt.close(fig)


def _fig11(ctx, sigma, u_relay, u_smooth, smc) -> None:
    fig, a = plt.subplots(figsize=(7, 4.5))
    a.plot(sigma, u_relay, "r--", label="relay + linear (24)")
    a.plot(sigma, u_smooth, "b-", label=f"smoothed (sigmoid, eps = {smc.eps:.3g})")
    for s in (-1, 1):
        a.axvline(s * smc.boundary_layer, color="0.6", lw=0.8)
        a.axhline(s * smc.bound_V, color="0.6", lw=0.8, ls=":")
    a.set_xlabel("sigma (distance to the sliding surface)")
    a.set_ylabel("u_sw [V]")
    a.set_title("Fig. 11: switching control; bound (26) dotted, boundary layer grey")
    a.grid(True, lw=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig11_switching.png", dpi=120)
    plt.close(fig)

