"""The fine actuator's tamed PID (12), discretised (Tustin, prewarped at the crossover).

    u_pid[n] = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) e[n],   e = r - x_f   (m -> V)

Coefficients from :class:`dsa_mj.design.PIDDesign`; the difference equation is in
:mod:`dsa_mj.control.iir` (transposed direct form II, integrator pole at z = 1 exactly).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dsa_mj.control.iir import IIRFilter

if TYPE_CHECKING:  # the design types only; importing dsa_mj.design would load python-control
    from dsa_mj.design import PIDDesign


class TamedPID:
    """Discrete tamed PID (12). ``step(e)`` takes the error r - x_f (m) and returns u_pid (V)."""

    def __init__(self, pid: PIDDesign):
        self._f = IIRFilter(pid.b, pid.a)
        self.u = 0.0

    def reset(self) -> None:
        """Zero error, zero output, zero integrator."""
        self._f.reset(0.0)
        self.u = 0.0

    def step(self, e: float) -> float:
        """(12) at tick n: u_pid[n] from e[n] (m); returns V."""
        self.u = u = self._f.step(e)
        return u
