"""Models fitted to measured frequency responses, and the fits (Sec. 3.1-3.2, Table 1).

* :func:`fit_frf`: weighted nonlinear least squares of any parametric model to a complex FRF, with
  standard errors (:class:`FitResult`, :class:`Estimate`). The residual of line i is
  (M(theta, f_i) - H_i) / sigma_i, real and imaginary parts stacked (each part has variance
  sigma_i^2 / 2 when sigma_i is the rms error of the complex estimate); sigma_i is floored at
  ``rel_floor`` |H_i| (a line measured "too well" otherwise dominates, and the model is not exact
  to 1e-4). Positive parameters are fitted as their logarithms (scipy.optimize.least_squares,
  Levenberg-Marquardt); the covariance is (J^T J)^-1 scaled by the reduced chi-square when that
  exceeds 1 (model error, or noise underestimated), and the standard error of each parameter is
  sqrt of its diagonal, mapped back to linear units (delta method).
* :func:`fit_second_order_fine`, :func:`fit_mass_line`: the paper's fits in closed form (linear
  least squares, a known delay removed first): the fine actuator (2) and the coarse mass line (7).
* :func:`resonance_frequency`: a mode's frequency, the peak of a magnitude refined by a parabola.
* :func:`zoh_response`: the model side of a record at the ticks: a continuous state-space model
  behind the DAC's zero-order hold, sampled, exactly.

f in Hz, H complex in units(y)/units(u); SI units throughout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

from dsa_mj.measure.checks import as_number, as_signal, same_length

#: the relative accuracy claimed of a fitted FRF model: each line's standard error is floored at this
#: times |H| in a fit (and in the test of its residual, dsa_mj.measure.adequacy)
MODEL_REL_FLOOR = 1e-3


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
            f_hz: np.ndarray, H: np.ndarray, sigma: np.ndarray, *, rel_floor: float = MODEL_REL_FLOOR,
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


def _frf_for_fit(f, H, delay_s, weights, f_range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked (omega, H with the known delay removed, weights) restricted to f_range."""
    f = as_signal("f", f)
    H = as_signal("H", H, complex_ok=True)
    same_length(f=f, H=H)
    delay_s = as_number("delay_s", delay_s)
    w = np.ones_like(f) if weights is None else as_signal("weights", weights)
    same_length(f=f, weights=w)
    if (w < 0).any():
        raise ValueError("weights must be >= 0")
    keep = np.ones(f.size, dtype=bool)
    if f_range is not None:
        lo, hi = (as_number("f_range[0]", f_range[0]), as_number("f_range[1]", f_range[1], allow_inf=True))
        keep = (f >= lo) & (f <= hi)
    f, H, w = f[keep], H[keep], w[keep]
    if (f <= 0).any():
        raise ValueError("f must be > 0 Hz for a fit (drop the DC bin)")
    if (H == 0).any():
        raise ValueError("H has zeros: no response to fit at some frequencies")
    if np.count_nonzero(w) < 3:
        raise ValueError(f"need at least 3 weighted frequency points to fit, got {np.count_nonzero(w)}")
    omega = 2 * np.pi * f
    return omega, H * np.exp(1j * omega * delay_s), w


def fit_second_order_fine(f, H, m_f: float, *, delay_s: float = 0.0, weights=None,
                          f_range: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """Fit (2)'s model H(s) = K_af / (m_f s^2 + c s + k) to a measured u_f -> x_f FRF, m_f known.

    f: Hz (N,); H: m/V complex (N,); m_f: fine moving mass, kg (Sec. 3.1). Linear least squares
    on 1/H = (m_f/K_af) s^2 + (c/K_af) s + k/K_af, each frequency weighted by |H| (relative
    error, so the high-frequency points do not dominate) times ``weights`` (e.g. coherence).
    delay_s: a known pure delay (s) removed before fitting, e.g. the sample-and-hold's Ts/2 plus
    any computation delay; left in, its phase lag is read as (negative) damping. f_range: (lo, hi) Hz to
    use, e.g. (1, 2000) to leave out the ~6 kHz mode. Returns (k in N/m, c in N s/m, K_af in N/V).
    """
    m_f = as_number("m_f", m_f, positive=True)
    omega, H, w = _frf_for_fit(f, H, delay_s, weights, f_range)
    g = 1.0 / H
    rw = w * np.abs(H)
    zero = np.zeros_like(omega)
    # unknowns theta = (1/K_af, c/K_af, k/K_af); real rows: -m_f w^2 a + d, imaginary rows: w b
    A = np.vstack([np.column_stack([-m_f * omega**2, zero, np.ones_like(omega)]),
                   np.column_stack([zero, omega, zero])])
    b = np.concatenate([g.real, g.imag])
    W = np.concatenate([rw, rw])
    theta, *_ = np.linalg.lstsq(A * W[:, None], b * W, rcond=None)
    inv_K, c_over_K, k_over_K = theta
    if not np.isfinite(theta).all() or inv_K == 0:
        raise ValueError("fit is degenerate: the data do not determine K_af")
    K_af = 1.0 / inv_K
    return float(k_over_K * K_af), float(c_over_K * K_af), float(K_af)


def fit_mass_line(f, H, m_c: float, *, delay_s: float = 0.0, weights=None,
                  f_range: tuple[float, float] | None = None) -> float:
    """Fit (7)'s mass line H(s) = K_ac / (m_c s^2) to a measured u_c -> x_c FRF, m_c known.

    f: Hz (N,); H: m/V complex (N,); m_c: coarse moving mass, kg. Least squares of the relative
    complex error |K_ac g / H - 1| (g = 1/(m_c s^2)) times ``weights``; delay_s, f_range as in
    ``fit_second_order_fine`` (keep below the ~240 Hz mode, e.g. (5, 100)). Returns K_ac, N/V.
    """
    m_c = as_number("m_c", m_c, positive=True)
    omega, H, w = _frf_for_fit(f, H, delay_s, weights, f_range)
    g = -1.0 / (m_c * omega**2)  # 1/(m_c s^2) at s = j omega
    rw2 = (w / np.abs(H)) ** 2
    return float(np.sum(rw2 * (g * H).real) / np.sum(rw2 * g * g))


def resonance_frequency(f, mag, f_lo: float, f_hi: float) -> float:
    """Frequency of the largest peak of ``mag`` in [f_lo, f_hi] Hz, refined by a parabola through
    log(mag) at the peak and its neighbours; nan if the maximum is at the band's edge (no peak).

    f: Hz (N,), increasing; mag: magnitude > 0 (N,), e.g. |H| or, for a mode on a mass line,
    |H| (2 pi f)^2.
    """
    f = as_signal("f", f, min_len=3)
    mag = as_signal("mag", mag, min_len=3)
    same_length(f=f, mag=mag)
    f_lo = as_number("f_lo", f_lo)
    f_hi = as_number("f_hi", f_hi)
    idx = np.flatnonzero((f >= f_lo) & (f <= f_hi))
    if idx.size < 3:
        raise ValueError(f"fewer than 3 frequency points in [{f_lo!r}, {f_hi!r}] Hz")
    if (mag[idx] <= 0).any():
        raise ValueError("mag must be > 0")
    i = int(idx[np.argmax(mag[idx])])
    if i in (idx[0], idx[-1]):
        return math.nan
    x = f[i - 1:i + 2]
    yv = np.log(mag[i - 1:i + 2])
    a, b, _ = np.polyfit(x - x[1], yv, 2)
    return float(x[1] - b / (2 * a)) if a < 0 else float(f[i])


def zoh_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, f_hz: np.ndarray, fs: float) -> np.ndarray:
    """u[n] -> y[n] of the continuous x' = A x + B u, y = C x (single input, single output) behind a
    zero-order hold, sampled at fs (Hz): H(z) = C (zI - Ad)^-1 Bd with [Ad Bd; 0 1] = expm([A B; 0 0] Ts).

    Build A in physical coordinates (masses, springs): a transfer function's companion form is too
    ill-conditioned for the coarse stage's sixth-order models (cont2discrete's answer then jumps by
    tens of percent for a 1e-8 change of a damping ratio).
    """
    A, B, C = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C))
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A, B.reshape(n, 1)
    E = expm(M / fs)
    Ad, Bd = E[:n, :n], E[:n, n]
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) / fs)
    rhs = np.broadcast_to(Bd, (z.size, n))[..., None]
    X = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - Ad[None], rhs)
    return (C.reshape(1, n) @ X)[:, 0, 0]
