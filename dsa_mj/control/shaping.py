"""The coarse reference shaping filter G_ffc (Sec. 4.4), discretised by Tustin.

    r_c[n] = G_ffc(z) v[n],   v = (1 - alpha) r + alpha x_f    (m -> m, DC gain 1)

run as a cascade of second-order sections G_ffc = G_1 G_2 ... (each in transposed direct form II,
each with DC gain 1): better conditioned than the direct form of the triple pole at z = 0.94.

G_ffc is a proper approximate inverse of the sliding dynamics (21) (see
:class:`dsa_mj.design.ShapingDesign`), so that x_c follows v without the sliding loop's lag.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dsa_mj.control.iir import IIRFilter

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import ShapingDesign


class ShapingFilter:
    """Discrete G_ffc. ``step(v)`` takes the blended reference (m) and returns r_c (m)."""

    def __init__(self, gd: ShapingDesign):
        self._sections = [IIRFilter(sec[:3], sec[3:]) for sec in gd.sos_z]
        self.y = 0.0

    def reset(self, v0: float = 0.0) -> None:
        """At rest with a constant input v0 (m): every section in steady state, output r_c = v0."""
        u = float(v0)
        for sec in self._sections:
            sec.reset(u)
            u = sec.dc_gain * u
        self.y = u

    def step(self, v: float) -> float:
        """r_c[n] from v[n] (m)."""
        for sec in self._sections:
            v = sec.step(v)
        self.y = v
        return v
