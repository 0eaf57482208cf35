"""Benchmark: the lead-lag compensator on K_ac P_c (5) (Sec. 4.5), designed for a crossover."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct

from dsa_mj.design.lti import TWO_PI, coarse_plant_tf, freq_response, margins, sample_with_delay, tf_coeffs
from dsa_mj.design.params import DesignParams, NominalModel


@dataclass(frozen=True)
class LeadLagDesign:
    """C_ll(s) = K (s + z_lead)(s + z_lag) / ((s + p_lead)(s + p_lag)), e_c (m) -> u_c (V), Sec. 4.5.

    Designed on K_ac P_c(s) = K_ac/(m_c s^2) for the crossover f_c = DesignParams.leadlag_crossover_hz:
    the lead's zero and pole sit at f_c/sqrt(r) and f_c sqrt(r) (maximum lead at f_c), the lag's zero
    a decade below f_c and its pole leadlag_lag_boost lower (static stiffness against friction);
    K makes |L(j 2 pi f_c)| = 1. Second order, as the paper states. Discretised by Tustin
    prewarped at f_c. zeros_hz/poles_hz are the (positive) corner frequencies. The sampled-data
    figures are on the plant behind the DAC's hold with the command delay d (``delay_s``);
    ``*_no_delay_*`` with d = 0.
    """

    gain: float
    zeros_hz: tuple[float, float]
    poles_hz: tuple[float, float]
    num_s: tuple[float, ...]
    den_s: tuple[float, ...]
    num_z: tuple[float, ...]
    den_z: tuple[float, ...]
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float  #: downward gain margin (the double integrator is conditionally stable)
    peak_sensitivity_db: float
    delay_s: float  #: the command delay d in the sampled-data figures, s
    crossover_sampled_hz: float
    phase_margin_sampled_deg: float
    gain_margin_sampled_db: float  #: downward gain margin of the sampled loop
    crossover_sampled_no_delay_hz: float
    phase_margin_sampled_no_delay_deg: float


def leadlag_tf(ll: LeadLagDesign) -> ct.TransferFunction:
    """C_ll(s) of ``ll`` as a python-control transfer function."""
    return ct.tf(list(ll.num_s), list(ll.den_s))


def design_leadlag(model: NominalModel, params: DesignParams, ts: float,
                   delay_s: float = 0.0) -> LeadLagDesign:
    """The lead-lag benchmark (Sec. 4.5) on K_ac P_c(s) for a crossover of leadlag_crossover_hz."""
    fc = params.leadlag_crossover_hz
    wc = TWO_PI * fc
    r = math.sqrt(params.leadlag_lead_ratio)
    z_lead, p_lead = wc / r, wc * r
    z_lag = wc / params.leadlag_lag_zero_ratio
    p_lag = z_lag / params.leadlag_lag_boost
    s = ct.tf("s")
    shape = (s + z_lead) * (s + z_lag) / ((s + p_lead) * (s + p_lag))
    P = coarse_plant_tf(model)
    K = 1.0 / abs(freq_response(shape * P, fc)[0])
    C = K * shape
    m = margins(C * P, "the lead-lag loop (continuous)")
    num_s, den_s = tf_coeffs(C)
    Cd = ct.sample_system(C, ts, "tustin", prewarp_frequency=wc)
    num_z, den_z = tf_coeffs(Cd)
    md = margins(Cd * sample_with_delay(P, ts, delay_s), "the lead-lag loop (sampled)")
    nd = md if delay_s == 0.0 else margins(Cd * sample_with_delay(P, ts, 0.0), "the lead-lag loop (sampled)")
    return LeadLagDesign(
        gain=K, zeros_hz=(z_lead / TWO_PI, z_lag / TWO_PI), poles_hz=(p_lead / TWO_PI, p_lag / TWO_PI),
        num_s=num_s, den_s=den_s, num_z=num_z, den_z=den_z,
        crossover_hz=m["crossover_hz"], phase_margin_deg=m["phase_margin_deg"],
        gain_margin_db=m["gain_margin_down_db"], peak_sensitivity_db=m["peak_sensitivity_db"],
        delay_s=delay_s,
        crossover_sampled_hz=md["crossover_hz"], phase_margin_sampled_deg=md["phase_margin_deg"],
        gain_margin_sampled_db=md["gain_margin_down_db"],
        crossover_sampled_no_delay_hz=nd["crossover_hz"],
        phase_margin_sampled_no_delay_deg=nd["phase_margin_deg"],
    )


def leadlag_complementary_sensitivity(model: NominalModel, ll: LeadLagDesign) -> ct.TransferFunction:
    """T_ll = L/(1 + L), L = C_ll K_ac P_c: the benchmark's r_c -> x_c (Fig. 10, red dashed)."""
    return ct.feedback(leadlag_tf(ll) * coarse_plant_tf(model), 1)
