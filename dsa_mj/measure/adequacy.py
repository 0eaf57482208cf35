"""Is the model adequate to the data? Tests of a fit's residual against the measurement's own noise.

Each test returns a :class:`Check`: its statistic, the threshold the statistic may not exceed, the
p-value (the probability of a statistic at least as large if the model were right, the noise as
measured) and whether it passed. Every threshold is set by the same false-alarm probability
:data:`FALSE_ALARM`: on a rig the model matches, a check fails with probability ~1e-3 (less where the
test is conservative, as noted), whatever the seed.

* :func:`frf_residual`: an FRF fit's chi-square per degree of freedom, each line's residual over its
  standard error from the spread over the averages (dsa_mj.measure.frf), against its distribution
  when that error is itself estimated from ``averages`` periods (an F law per line).
* :func:`spectral_lines`: the largest ratio of a measured Welch PSD to the model's PSD (narrow peaks:
  a periodic disturbance), against the chi-square law of a Welch bin, over all the bins tested.
* :func:`variance_homogeneity`: Bartlett's test of equal variances across segments of a record
  (non-stationarity), with the segments' degrees of freedom those of the coloured record.

Arrays 1-D; SI units; f in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special, stats

from dsa_mj.measure.checks import as_count, as_number, as_signal, same_length

#: the probability that a check fails on a rig whose model is right (each check, each calibration)
FALSE_ALARM = 1e-3
#: Monte-Carlo draws of a residual's null distribution (seeded: the same threshold on every run)
NULL_DRAWS = 20000
#: the squared correlation of adjacent Hann segments at 50 % overlap (Welch 1967; Percival & Walden 7.2)
HANN_OVERLAP_RHO2 = 0.0278


@dataclass(frozen=True)
class Check:
    """One adequacy test of one fit. name: what is checked ("fine FRF fit", ...); test: the statistic
    and its law; statistic, threshold: fails when statistic > threshold; p_value: under the model
    (nan for a tolerance that is not a noise bound); figure: the statistic in words ("residual 7.9x
    its noise"); meaning: what a failure says of the rig; parameters: the TOML paths the checked fit
    determined."""

    name: str
    test: str
    statistic: float
    threshold: float
    p_value: float
    figure: str
    meaning: str = "the model does not explain the data"
    parameters: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return bool(self.statistic <= self.threshold)

    def p_text(self) -> str:
        """", p = 1.5e-04" (p below 1e-300: "p < 1e-300"; "" for a tolerance without one)."""
        if math.isnan(self.p_value):
            return ""
        return ", p < 1e-300" if self.p_value < 1e-300 else f", p = {self.p_value:.2g}"

    def why(self) -> str:
        """One clause: what failed and by how much ("" when it passed)."""
        return "" if self.passed else f"{self.name}: {self.figure}{self.p_text()}"

    def to_dict(self) -> dict:
        return {"name": self.name, "test": self.test, "statistic": self.statistic,
                "threshold": self.threshold, "p_value": self.p_value, "false_alarm": FALSE_ALARM,
                "passed": self.passed, "figure": self.figure, "why": self.why(), "meaning": self.meaning,
                "parameters": list(self.parameters)}


def frf_residual(H, H_model, H_std, averages: int | None, rel_floor: float, false_alarm: float = FALSE_ALARM,
                 seed: int = 0) -> tuple[float, float, float]:
    """(chi-square per degree of freedom, its threshold, p) of an FRF fit.

    Each line's |H_model - H|^2 / sigma^2, sigma = max(H_std, rel_floor |H|) (the fit's weights,
    dsa_mj.measure.fit), averaged over the lines. With sigma the standard error of the mean of
    ``averages`` periods (complex, Gaussian) each term is F(2, 2 (averages - 1)) distributed; their
    mean has no closed-form law, so its (1 - false_alarm) quantile and the p-value come from
    :data:`NULL_DRAWS` seeded draws. averages None: the error is known, each term is chi2(2) / 2.
    The fitted parameters make the residual smaller than the law says: the test is conservative.
    """
    H = as_signal("H", H, complex_ok=True)
    H_model = as_signal("H_model", H_model, complex_ok=True)
    H_std = as_signal("H_std", H_std, allow_nan=True)
    same_length(H=H, H_model=H_model, H_std=H_std)
    rel_floor = as_number("rel_floor", rel_floor)
    sigma = np.maximum(np.nan_to_num(H_std, nan=np.inf), rel_floor * np.abs(H))
    ok = np.isfinite(sigma) & (sigma > 0)
    if np.count_nonzero(ok) < 1:
        raise ValueError("no line has a finite standard error")
    terms = np.abs(H_model[ok] - H[ok]) ** 2 / sigma[ok] ** 2
    stat, n = float(terms.mean()), terms.size
    if averages is None:
        law = stats.chi2(2 * n)
        return stat, float(law.isf(false_alarm) / (2 * n)), float(law.sf(2 * n * stat))
    averages = as_count("averages", averages, 2)
    rng = np.random.default_rng(seed)
    null = rng.f(2, 2 * (averages - 1), size=(NULL_DRAWS, n)).mean(axis=1)
    threshold = float(np.quantile(null, 1 - false_alarm))
    p = (1 + np.count_nonzero(null >= stat)) / (NULL_DRAWS + 1)
    return stat, threshold, float(p)


def welch_dof(segments: int) -> float:
    """The equivalent degrees of freedom of a Welch PSD bin, Hann window, 50 % overlap: 2K / (1 + 2
    rho^2 (K - 1) / K) for K segments (Percival & Walden, Spectral Analysis, (292b))."""
    k = as_count("segments", segments, 1)
    return 2.0 * k / (1.0 + 2.0 * HANN_OVERLAP_RHO2 * (k - 1) / k)


def spectral_lines(P, P_model, dof: float,
                   false_alarm: float = FALSE_ALARM) -> tuple[float, float, float, int]:
    """(largest P / P_model, its threshold, p, index of that bin): narrow peaks above a model PSD.

    Each Welch bin of a Gaussian signal is P_model chi2(dof) / dof; the largest of M bins exceeds t
    with probability 1 - (1 - sf(t))^M (bins taken as independent: adjacent Hann bins are
    correlated, so the test is conservative). ``P_model`` should be the level the bins scatter about
    (a fit in log-PSD reads it low by exp(psi(dof/2) - ln(dof/2)): :func:`log_psd_bias`).
    """
    P = as_signal("P", P)
    P_model = as_signal("P_model", P_model)
    same_length(P=P, P_model=P_model)
    dof = as_number("dof", dof, positive=True)
    if (P_model <= 0).any():
        raise ValueError("P_model must be > 0")
    ratio = P / P_model
    i = int(np.argmax(ratio))
    m = ratio.size
    per_bin = -math.expm1(math.log1p(-false_alarm) / m)  # 1 - (1 - false_alarm)^(1/m)
    threshold = float(stats.chi2.isf(per_bin, dof) / dof)
    sf = float(stats.chi2.sf(ratio[i] * dof, dof))
    p = float(-math.expm1(m * math.log1p(-sf))) if sf < 1 else 1.0
    return float(ratio[i]), threshold, p, i


def log_psd_bias(dof: float) -> float:
    """The mean of ln(chi2(dof) / dof), psi(dof/2) - ln(dof/2) (< 0): how far below the PSD's level a
    least-squares fit in log-PSD sits."""
    dof = as_number("dof", dof, positive=True)
    return float(special.digamma(dof / 2) - math.log(dof / 2))


def equivalent_dof(P, df: float, duration_s: float) -> float:
    """The degrees of freedom of a variance estimated over ``duration_s`` of a Gaussian signal with
    one-sided PSD P (bins df Hz apart): 2 B T with B = (sum P df)^2 / sum P^2 df its equivalent
    bandwidth (Bendat & Piersol, Random Data, 8.52)."""
    P = as_signal("P", P)
    df = as_number("df", df, positive=True)
    duration_s = as_number("duration_s", duration_s, positive=True)
    B = float(np.sum(P) ** 2 * df / np.sum(P**2))
    return 2.0 * B * duration_s


def variance_homogeneity(x, segments: int, dof: float,
                         false_alarm: float = FALSE_ALARM) -> tuple[float, float, float, float]:
    """(Bartlett's statistic, threshold, p, largest / smallest segment variance) of ``x`` cut into
    ``segments`` equal parts (each less its mean), each segment's variance having ``dof`` degrees
    of freedom (:func:`equivalent_dof`; a coloured record has far fewer than its samples).

    B = dof [k ln(mean s_i^2) - sum ln s_i^2] / (1 + (k + 1) / (3 k dof)) is chi2(k - 1) when the
    variances are equal (Bartlett 1937; scipy.stats.bartlett is the same with dof = n_i - 1, right
    only for white samples).
    """
    x = as_signal("x", x, min_len=4)
    k = as_count("segments", segments, 2)
    dof = as_number("dof", dof, positive=True) - 1.0  # each segment less its own mean
    if dof <= 0:
        raise ValueError("each segment needs more than one degree of freedom")
    n = x.size // k
    seg = x[:n * k].reshape(k, n)
    var = seg.var(axis=1)
    if (var <= 0).any():
        raise ValueError("a segment has no variance")
    B = dof * (k * math.log(var.mean()) - float(np.sum(np.log(var)))) / (1 + (k + 1) / (3 * k * dof))
    law = stats.chi2(k - 1)
    return float(B), float(law.isf(false_alarm)), float(law.sf(B)), float(var.max() / var.min())
