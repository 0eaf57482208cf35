"""The benchmark's lead-lag compensator on the coarse actuator (Sec. 4.5), discretised by Tustin.

    u_ll[n] = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) e_c[n],   e_c = r_c - xhat_c  (m -> V)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dsa_mj.control.iir import IIRFilter

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import LeadLagDesign


class LeadLag:
    """Discrete lead-lag (Sec. 4.5). ``step(e_c)`` takes r_c - xhat_c (m) and returns V."""

    def __init__(self, ll: LeadLagDesign):
        self._f = IIRFilter(ll.num_z, ll.den_z)
        self.u = 0.0

    def reset(self) -> None:
        """Zero error, zero output."""
        self._f.reset(0.0)
        self.u = 0.0

    def step(self, e_c: float) -> float:
        """Lead-lag output at tick n from e_c[n] (m); returns V."""
        self.u = u = self._f.step(e_c)
        return u
