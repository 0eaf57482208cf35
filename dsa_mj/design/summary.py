"""``dsa-mj design [--json] [--config FILE]``: every quantity of the design, as a table or JSON."""

from __future__ import annotations

import json
import math
from typing import Any

from dsa_mj.design.failure import DesignError
from dsa_mj.design.full_design import make_design
from dsa_mj.params import RigParams


def print_design(as_json: bool = False, params: RigParams | None = None, source: str | None = None) -> None:
    """``dsa-mj design [--json] [--config FILE]``: every design quantity of the design from ``params``
    (default: the nominal rig). Parameters no design can be made from: DesignError, one line,
    after ``source`` (where they came from, e.g. the config file) if given."""
    try:
        d = make_design(params=params)
    except DesignError as e:
        raise DesignError(f"{source}: {e}" if source else str(e)) from None
    if as_json:
        print(json.dumps(d.to_dict(), indent=2))
        return
    p, k, s, g, ll = d.pid, d.kalman, d.smc, d.gffc, d.leadlag
    m = d.model

    def row(name: str, value: str) -> None:
        print(f"  {name:<38s} {value}")

    def nums(v: Any) -> str:
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"

    print(f"dsa-mj controller design (fs = {d.fs:g} Hz, Ts = {d.ts:.3g} s, command delay d = "
          f"{d.delay_s * 1e6:.3g} us)")
    print(f"plant model (Table 1): m_f = {m.m_f:.4g} kg, k = {m.k:g} N/m, c = {m.c:g} N s/m, "
          f"K_af = {m.K_af:g} N/V, m_c = {m.m_c:g} kg, K_ac = {m.K_ac:g} N/V")
    print("fine loop: tamed PID (12)")
    row("C(s) gain, zeros, pole", f"{p.gain:.4g} V/m, {nums(p.zeros_hz)} Hz, {p.pole_hz:g} Hz")
    row(f"discrete ({p.method}, prewarp {p.prewarp_hz:.1f} Hz) b", nums(p.b))
    row("discrete a", nums(p.a))
    row("crossover, phase margin (continuous)", f"{p.crossover_hz:.1f} Hz, {p.phase_margin_deg:.2f} deg")
    row("|S| at 40, 80 Hz (continuous)", f"{p.sensitivity_db_40hz:.1f} dB, {p.sensitivity_db_80hz:.1f} dB")
    row("peak |S| (continuous)", f"{p.peak_sensitivity_db:.2f} dB")
    row(f"sampled (ZOH + coil lag + d = {p.delay_s * 1e6:.3g} us) PM",
        f"{p.phase_margin_sampled_deg:.2f} deg at {p.crossover_sampled_hz:.1f} Hz, "
        f"GM {p.gain_margin_sampled_db:.2f} dB at {p.gain_margin_sampled_hz:.0f} Hz")
    row("  without the delay (d = 0) PM",
        f"{p.phase_margin_sampled_no_delay_deg:.2f} deg at {p.crossover_sampled_no_delay_hz:.1f} Hz, "
        f"GM {p.gain_margin_sampled_no_delay_db:.2f} dB at {p.gain_margin_sampled_no_delay_hz:.0f} Hz")
    row("  the delay costs", f"{p.phase_margin_sampled_no_delay_deg - p.phase_margin_sampled_deg:.2f} deg, "
        f"{p.gain_margin_sampled_no_delay_db - p.gain_margin_sampled_db:.2f} dB "
        f"(360 f_c d = {360 * p.crossover_sampled_hz * p.delay_s:.2f} deg)")
    row("sampled-data PM without coil lag", f"{p.phase_margin_sampled_no_coil_deg:.2f} deg")
    row("sampled-data peak |S| (with d, without)",
        f"{p.peak_sensitivity_sampled_db:.2f} dB, {p.peak_sensitivity_sampled_no_delay_db:.2f} dB")
    print("observer: kalmd (8)-(11), current estimate x[n|n]")
    row("det U_o (10), k^2/m_f^2", f"{d.observability_det:.6g}, {(m.k / m.m_f) ** 2:.6g} 1/s^4")
    row("M (innovation gain)", nums(k.M))
    row("L = Ad M (predictor gain)", nums(k.L))
    row("Rd = n/Ts", f"{k.Rd:.4g} m^2")
    row("error poles (Hz, re+im)", ", ".join(f"{a:.1f}{b:+.1f}j" for a, b in k.error_poles_hz))
    row("steady-state std x_c, xdot_c (model)",
        f"{math.sqrt(k.P_current[2][2]):.3g} m, {math.sqrt(k.P_current[3][3]):.3g} m/s")
    dc = d.decoupling
    print(f"decoupling (Sec. 4.4): coupling-force estimate low-passed at {dc.lpf_hz:g} Hz "
          f"(pole {dc.pole:.6g})")
    row("fine loop as implemented: peak |S|",
        f"{dc.peak_sensitivity_db:.2f} dB at {dc.peak_sensitivity_hz:.0f} Hz")
    row("  |S| at 40, 80 Hz", f"{dc.sensitivity_db_40hz:.1f} dB, {dc.sensitivity_db_80hz:.1f} dB")
    row("  without the low-pass: peak |S|", f"{dc.peak_sensitivity_unfiltered_db:.2f} dB"
        if math.isfinite(dc.peak_sensitivity_unfiltered_db) else "unstable")
    print("coarse loop: SMC (17)-(26)")
    row("S (22)", nums(s.S))
    row("S B_au, S B_ad", f"{s.SB_au:.6g}, {s.SB_ad:.6g} 1/N")
    row("sliding poles (21) (Hz, re+im)", ", ".join(f"{a:.2f}{b:+.2f}j" for a, b in s.poles_hz))
    row("sliding r_c->x_c peak, 0 dB, -3 dB",
        f"{s.peak_db:.2f} dB at {s.peak_hz:.1f} Hz, {s.unity_gain_hz:.1f} Hz, {s.bandwidth_hz:.1f} Hz")
    row("bound (26) with d_c_max", f"{s.bound_V:.4f} V with {s.d_c_max_N:g} N")
    row("k_sw1, k_sw2, eps (sigmoid)", f"{s.k_sw1_V:.4g} V, {s.k_sw2:.4g} V, {s.eps:.4g}")
    row("boundary layer |sigma| <", f"{s.boundary_layer:.4g} (in-layer rate {s.layer_bandwidth_hz:g} Hz)")
    row("u_eq (20) gains on x_a, r_c", f"{nums(s.ueq_x)}, {s.ueq_r:.6g}")
    row("LPF ZOH Phi, Gamma", f"{nums(sum(s.lpf_Phi, ()))}, {nums(s.lpf_Gamma)}")
    print(f"coarse shaping filter G_ffc (order {g.order}, poles {g.pole_hz:g} Hz)")
    row("G_ffc(s) num, den", f"{nums(g.num_s)}, {nums(g.den_s)}")
    row("G_ffc(z) num, den (Tustin)", f"{nums(g.num_z)}, {nums(g.den_z)}")
    row(f"max |1 - T G_ffc| to {g.band_hz:g} Hz",
        f"{g.max_error_to_band:.4f} ({g.max_error_db_to_band:.3f} dB, {g.max_phase_deg_to_band:.2f} deg)")
    row("|G_ffc| at high frequency", f"{g.hf_gain:.4g}")
    print("benchmark: lead-lag (Sec. 4.5)")
    row("gain, zeros, poles", f"{ll.gain:.4g} V/m, {nums(ll.zeros_hz)} Hz, {nums(ll.poles_hz)} Hz")
    row("discrete num, den (Tustin)", f"{nums(ll.num_z)}, {nums(ll.den_z)}")
    row("crossover, phase margin", f"{ll.crossover_hz:.2f} Hz, {ll.phase_margin_deg:.2f} deg")
    row(f"sampled (d = {ll.delay_s * 1e6:.3g} us) PM, GM down",
        f"{ll.phase_margin_sampled_deg:.2f} deg at {ll.crossover_sampled_hz:.2f} Hz, "
        f"{ll.gain_margin_sampled_db:.2f} dB")
    row("  without the delay (d = 0) PM",
        f"{ll.phase_margin_sampled_no_delay_deg:.2f} deg at {ll.crossover_sampled_no_delay_hz:.2f} Hz")
    print(f"reference blend alpha = {d.alpha:g}; limits u_f <= {d.u_f_max:g} V, u_c <= {d.u_c_max:.4g} V")
