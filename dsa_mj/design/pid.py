"""Fine loop: the tamed PID (12) on K_af P_f (4), its Tustin discretisation and its margins."""

from __future__ import annotations

from dataclasses import dataclass

import control as ct

from dsa_mj.design.lti import TWO_PI, db, fine_plant_sampled, fine_plant_tf, freq_response, margins, tf_coeffs
from dsa_mj.design.params import DesignParams, NominalModel

#: frequencies at which the paper states the fine-loop sensitivity (Sec. 4.2, Fig. 8), Hz.
SENSITIVITY_CHECK_HZ = (40.0, 80.0)


def tamed_pid_tf(params: DesignParams) -> ct.TransferFunction:
    """C_PID(s) = K (s + 2 pi f_z1)(s + 2 pi f_z2) / (s (s + 2 pi f_p)) (12), e (m) -> u_f (V)."""
    s = ct.tf("s")
    z1, z2 = (TWO_PI * f for f in params.pid_zeros_hz)
    p = TWO_PI * params.pid_pole_hz
    return params.pid_gain * (s + z1) * (s + z2) / (s * (s + p))


@dataclass(frozen=True)
class PIDDesign:
    """Tamed PID (12), continuous and discrete, with the fine loop's margins.

    Discretisation: Tustin (bilinear) prewarped at the continuous crossover. It keeps the integrator
    at z = 1 and the controller's gain and phase exact at the crossover, where the phase margin is
    decided; the controller is biproper, so Tustin adds no delay (ZOH of a controller would add Ts/2).
    The DAC hold is a property of the plant and is in the sampled-data check: the discrete PID with
    the ZOH-discretised K_af P_f(s)/(tau s + 1), tau = L/R of the coil (a known, modelled lag of the
    rig, 5 deg at 1 kHz, so it belongs in the check; the margin without it is reported as well),
    with the command delay d (``delay_s``: u[n] applied at n Ts + d, the timing contract; exact
    fractional-delay ZOH, :func:`~dsa_mj.design.lti.sample_with_delay`). The ``*_sampled_*``
    figures are the loop the rig has (with d); ``*_no_delay_*`` the same loop with d = 0, for
    comparison (docs/design.md §11). The ~6 kHz second mode is left out of the controller model,
    as in the paper.

    b, a: u_pid[n] = (b0 + b1 z^-1 + b2 z^-2)/(1 + a1 z^-1 + a2 z^-2) e[n], e = r - x_f (m -> V).
    """

    gain: float
    zeros_hz: tuple[float, float]
    pole_hz: float
    method: str
    prewarp_hz: float
    tau_coil_s: float  #: the coil lag in the sampled-data check, s
    delay_s: float  #: the command delay d in the sampled-data check, s
    b: tuple[float, float, float]
    a: tuple[float, float, float]
    crossover_hz: float
    phase_margin_deg: float
    peak_sensitivity_db: float
    sensitivity_db_40hz: float
    sensitivity_db_80hz: float
    crossover_sampled_hz: float
    phase_margin_sampled_deg: float
    gain_margin_sampled_db: float  #: upward gain margin of the sampled loop
    gain_margin_sampled_hz: float  #: where: its phase crossover, Hz
    phase_margin_sampled_no_coil_deg: float  #: with the delay, without the coil lag
    peak_sensitivity_sampled_db: float
    sensitivity_sampled_db_40hz: float
    sensitivity_sampled_db_80hz: float
    crossover_sampled_no_delay_hz: float
    phase_margin_sampled_no_delay_deg: float
    gain_margin_sampled_no_delay_db: float
    gain_margin_sampled_no_delay_hz: float
    peak_sensitivity_sampled_no_delay_db: float


def design_pid(model: NominalModel, params: DesignParams, ts: float, tau_coil_s: float,
               delay_s: float = 0.0) -> PIDDesign:
    """The tamed PID (12), its Tustin discretisation and the margins (continuous and sampled-data,
    with the command delay ``delay_s`` and without)."""
    C = tamed_pid_tf(params)
    P = fine_plant_tf(model)
    cont = margins(C * P, "the fine loop (continuous)")
    S = ct.feedback(1, C * P)
    s40, s80 = (float(db(freq_response(S, f))[0]) for f in SENSITIVITY_CHECK_HZ)
    w_pre = TWO_PI * cont["crossover_hz"]
    Cd = ct.sample_system(C, ts, "tustin", prewarp_frequency=w_pre)
    b, a = tf_coeffs(Cd)
    Pd = fine_plant_sampled(model, ts, tau_coil_s, delay_s)
    sd = margins(Cd * Pd, "the fine loop (sampled, with the coil lag and the command delay)")
    sd0 = margins(Cd * fine_plant_sampled(model, ts, 0.0, delay_s),
                  "the fine loop (sampled, without the coil lag)")
    nd = sd if delay_s == 0.0 else margins(Cd * fine_plant_sampled(model, ts, tau_coil_s),
                                           "the fine loop (sampled, with the coil lag, no delay)")
    Sd = ct.feedback(1, Cd * Pd)
    sd40, sd80 = (float(db(freq_response(Sd, f))[0]) for f in SENSITIVITY_CHECK_HZ)
    return PIDDesign(
        gain=params.pid_gain, zeros_hz=tuple(params.pid_zeros_hz), pole_hz=params.pid_pole_hz,
        method="tustin", prewarp_hz=cont["crossover_hz"], tau_coil_s=tau_coil_s, delay_s=delay_s,
        b=b, a=a,  # type: ignore[arg-type]
        crossover_hz=cont["crossover_hz"], phase_margin_deg=cont["phase_margin_deg"],
        peak_sensitivity_db=cont["peak_sensitivity_db"],
        sensitivity_db_40hz=s40, sensitivity_db_80hz=s80,
        crossover_sampled_hz=sd["crossover_hz"], phase_margin_sampled_deg=sd["phase_margin_deg"],
        gain_margin_sampled_db=sd["gain_margin_up_db"], gain_margin_sampled_hz=sd["gain_margin_up_hz"],
        phase_margin_sampled_no_coil_deg=sd0["phase_margin_deg"],
        peak_sensitivity_sampled_db=sd["peak_sensitivity_db"],
        sensitivity_sampled_db_40hz=sd40, sensitivity_sampled_db_80hz=sd80,
        crossover_sampled_no_delay_hz=nd["crossover_hz"],
        phase_margin_sampled_no_delay_deg=nd["phase_margin_deg"],
        gain_margin_sampled_no_delay_db=nd["gain_margin_up_db"],
        gain_margin_sampled_no_delay_hz=nd["gain_margin_up_hz"],
        peak_sensitivity_sampled_no_delay_db=nd["peak_sensitivity_db"],
    )


def pid_discrete_tf(pid: PIDDesign, ts: float) -> ct.TransferFunction:
    """The discrete tamed PID of ``pid`` as a python-control transfer function (dt = ts)."""
    return ct.tf(list(pid.b), list(pid.a), ts)
