"""Coarse feedforward: the shaping filter G_ffc (Sec. 4.4), a proper approximate inverse of the
sliding dynamics, and its discretisation (second-order sections)."""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.signal as sps

from dsa_mj.design.lti import TWO_PI, as_matrix, db, freq_response, tf_coeffs
from dsa_mj.design.params import DesignParams
from dsa_mj.design.smc import SMCDesign

#: upper end of the band where G_ffc must invert the sliding dynamics (Sec. 4.3: ~15 Hz), Hz.
GFFC_CHECK_BAND_HZ = 15.0


@dataclass(frozen=True)
class ShapingDesign:
    """G_ffc(s) = N(s) / (1 + s/w_f)^m, a proper approximate inverse of the sliding dynamics T(s).

    T(s) = 1/D(s) is all-pole (order 4). The exact inverse D(s) would need a 4th-order low-pass and
    a gain of ~1e7 at high frequency to stay proper with a small lag. Instead N(s) is D(s)(1+s/w_f)^m
    truncated after s^m, so that T(s) G_ffc(s) = 1 + O(s^(m+1)): x_c follows r_c's ramps,
    parabolas (and cubics for m = 3) without a steady lag. |G_ffc| at high frequency (``hf_gain``,
    ~1.6e3 for the defaults) is far below D(s)'s but not small: alpha x_f's quantisation reaches r_c
    amplified ~800x; the SMC's LPF (16) and its boundary layer keep that out of u_c.
    num_s/den_s descending powers of s; num_z/den_z the Tustin discretisation (no prewarp: the
    response matters below 20 Hz, 1000x below fs), input (1 - alpha) r + alpha x_f (m), output r_c (m).
    sos_z: the same as second-order sections (b0, b1, b2, 1, a1, a2), DC gain exactly 1; the runtime
    uses them, since the direct form's triple pole at z = 0.94 leaves a DC gain error of ~2e-9
    (0.2 nm at 0.1 m) from coefficient rounding, the sections ~1e-11.
    max_error_to_band: max |1 - T G_ffc| up to GFFC_CHECK_BAND_HZ; hf_gain: |G_ffc(j inf)|.
    """

    order: int
    pole_hz: float
    num_s: tuple[float, ...]
    den_s: tuple[float, ...]
    num_z: tuple[float, ...]
    den_z: tuple[float, ...]
    sos_z: tuple[tuple[float, ...], ...]
    band_hz: float
    max_error_to_band: float
    max_error_db_to_band: float
    max_phase_deg_to_band: float
    hf_gain: float


def shaping_tf(smc: SMCDesign, order: int = DesignParams.gffc_order,
               pole_hz: float = DesignParams.gffc_pole_hz) -> ct.TransferFunction:
    """G_ffc(s) of :class:`ShapingDesign` from the sliding dynamics' 1/T(s) = D(s)."""
    tau = 1.0 / (TWO_PI * pole_hz)
    D = np.array(smc.sliding_den)  # ascending
    F = np.polynomial.polynomial.polypow([1.0, tau], order)
    N = np.polynomial.polynomial.polymul(D, F)[: order + 1]
    return ct.tf(N[::-1].tolist(), F[::-1].tolist())


def design_shaping(smc: SMCDesign, params: DesignParams, ts: float) -> ShapingDesign:
    """G_ffc, its discretisation and how close r_c -> x_c times G_ffc is to 1 up to ~15 Hz."""
    G = shaping_tf(smc, params.gffc_order, params.gffc_pole_hz)
    num_s, den_s = tf_coeffs(G)
    Gd = ct.sample_system(G, ts, "tustin")
    num_z, den_z = tf_coeffs(Gd)
    z, p, k = sps.bilinear_zpk(np.roots(num_s), np.roots(den_s), num_s[0] / den_s[0], 1.0 / ts)
    sos = sps.zpk2sos(np.real_if_close(z), np.real_if_close(p), float(np.real(k)))
    for sec in sos:  # each section to DC gain 1 (all of G_ffc's gain sits at DC = 1)
        sec[:3] *= np.sum(sec[3:]) / np.sum(sec[:3])
    T = ct.tf([1.0], list(smc.sliding_den[::-1]))
    f = np.linspace(0.01, GFFC_CHECK_BAND_HZ, 500)
    TG = freq_response(T * G, f)
    return ShapingDesign(
        order=params.gffc_order, pole_hz=params.gffc_pole_hz, num_s=num_s, den_s=den_s, num_z=num_z,
        den_z=den_z,
        sos_z=as_matrix(sos), band_hz=GFFC_CHECK_BAND_HZ, max_error_to_band=float(np.max(np.abs(1 - TG))),
        max_error_db_to_band=float(np.max(np.abs(db(TG)))),
        max_phase_deg_to_band=float(np.max(np.abs(np.angle(TG, deg=True)))),
        hf_gain=abs(num_s[0] / den_s[0]),
    )
