"""Weighted least squares of a parametric model to a measured complex FRF, with standard errors.

The residual of line i is (M(theta, f_i) - H_i) / sigma_i, real and imaginary parts stacked
(each part has variance sigma_i^2 / 2 when sigma_i is the rms error of the complex estimate);
sigma_i is floored at ``rel_floor`` |H_i| (a line measured "too well" otherwise dominates, and the
model is not exact to 1e-4). Positive parameters are fitted as their logarithms
(scipy.optimize.least_squares, Levenberg-Marquardt); the covariance is (J^T J)^-1 scaled by the
reduced chi-square when that exceeds 1 (model error, or noise underestimated), and the standard
error of each parameter is sqrt of its diagonal, mapped back to linear units (delta method).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass(frozen=True)
class Estimate:
    """A fitted or measured quantity: value and standard error in ``unit`` (SI)."""

    value: float
    std: float
    unit: str

    def to_dict(self) -> dict:
        return {"estimate": self.value, "std": self.std, "unit": self.unit}


@dataclass(frozen=True)
class FitResult:
    """Fitted parameters by name, their standard errors, the reduced chi-square and the lines used."""

    values: dict[str, float]
    std: dict[str, float]
    chi2_red: float
    n_lines: int
    success: bool
    message: str

    def estimate(self, name: str, unit: str) -> Estimate:
        return Estimate(self.values[name], self.std[name], unit)


def fit_frf(model: Callable[[dict[str, float], np.ndarray], np.ndarray], x0: dict[str, float],
            f_hz: np.ndarray, H: np.ndarray, sigma: np.ndarray, *, rel_floor: float = 1e-3,
            positive: Sequence[str] | None = None, scales: dict[str, float] | None = None) -> FitResult:
    """Fit ``model(params, f) -> H(f)`` to (f_hz, H, sigma); x0: start values by name.

    positive: names fitted as logarithms (default: all, which must then start > 0); the others are
    fitted as value / scale (``scales``, default 1), so that every unknown is of order one (a delay
    of microseconds next to log-parameters otherwise stops the solver on its step tolerance).
    """
    scales = scales or {}
    names = list(x0)
    positive = set(names if positive is None else positive)
    f = np.asarray(f_hz, dtype=float)
    H = np.asarray(H, dtype=complex)
    s = np.maximum(np.asarray(sigma, dtype=float), rel_floor * np.abs(H)) / math.sqrt(2.0)
    ok = np.isfinite(H) & np.isfinite(s) & (s > 0)
    f, H, s = f[ok], H[ok], s[ok]
    if f.size * 2 <= len(names):
        raise ValueError(f"{f.size} usable lines cannot determine {len(names)} parameters")

    def unpack(z: np.ndarray) -> dict[str, float]:
        return {n: (math.exp(v) if n in positive else float(v) * scales.get(n, 1.0))
                for n, v in zip(names, z, strict=True)}

    def residual(z: np.ndarray) -> np.ndarray:
        d = (model(unpack(z), f) - H) / s
        return np.concatenate((d.real, d.imag))

    z0 = np.array([math.log(x0[n]) if n in positive else float(x0[n]) / scales.get(n, 1.0) for n in names])
    sol = least_squares(residual, z0, method="lm", xtol=1e-12, ftol=1e-12)
    dof = max(1, 2 * f.size - len(names))
    chi2_red = float(np.sum(sol.fun**2) / dof)
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J) * max(1.0, chi2_red)
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.full(len(names), np.inf)
    values = unpack(sol.x)
    std = {n: (values[n] * sd[i] if n in positive else float(sd[i]) * scales.get(n, 1.0))
           for i, n in enumerate(names)}
    return FitResult(values=values, std=std, chi2_red=chi2_red, n_lines=int(f.size),
                     success=bool(sol.success), message=str(sol.message))
