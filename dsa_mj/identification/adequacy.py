"""Does each fit of the identification explain its data? One or more adequacy checks per fit
(the tests are dsa_mj/measure/adequacy.py's; each threshold has a false-alarm probability of 1e-3),
each naming the TOML paths the fit determined, so that a failure marks them in calibrated.toml,
result.json and calibrate's summary (dsa_mj/twin/calibrate.py, dsa_mj/cli/calibrate_report.py).

* **fine FRF fit** (u_f -> x_f in closed loop): the fit's chi-square per degree of freedom against
  its law with the standard errors from the spread over the periods;
* **coarse FRF fit, sliding** and **at rest**: the same for each of the joint fit's two FRFs;
* **floor: lines**: the 0 V records' Welch PSDs (x_f and x_c) against the fitted floor model's PSD,
  3 Hz-1 kHz (:data:`LINES_BAND_HZ`): a narrow peak far above it is a periodic disturbance;
* **floor: stationarity**: Bartlett's test of the variance of 8 segments of each record (a
  disturbance that comes and goes, a transient);
* **friction: direction-independent force**: the rms of g(x) (half the sum of the forces out and
  back: cogging, a cable, the rail's tilt), which the twin does not have, against
  :data:`G_MAX_FRACTION` of the friction's standard deviation along the rail.

Units SI; the figures in the checks' words are in human units (nm, mm).
"""

from __future__ import annotations

import math

import numpy as np

from dsa_mj.identification.coarse import CoarseResult
from dsa_mj.identification.fine import FineResult
from dsa_mj.identification.floor import SETTLE_S, Chain, FloorResult, heads_psd
from dsa_mj.identification.friction import FrictionResult
from dsa_mj.measure import adequacy as A
from dsa_mj.measure.fit import MODEL_REL_FLOOR

#: the TOML paths each fit determines (what a failed check marks)
FINE_PARAMETERS = ("fine.k_N_per_m", "fine.c_N_s_per_m", "fine.K_af_N_per_V")
SLIDING_PARAMETERS = ("coarse.K_ac_N_per_V", "frame.m_kg", "frame.k_N_per_m", "frame.c_N_s_per_m",
                      "frame.mode_hz", "frame.zeta")
REST_PARAMETERS = ("coarse.k_presliding_N_per_m", "coarse.c_presliding_N_s_per_m")
FLOOR_PARAMETERS = ("floor.rms_m", "floor.mode_hz", "floor.zeta", "sensor.noise_std_m")
FRICTION_PARAMETERS = ("friction.mean_N", "friction.std_N", "friction.min_N", "friction.max_N",
                       "friction.map_file")
#: where the 0 V spectra are searched for lines, Hz: the floor model's band and the chain's up to
#: 1 kHz; above, the heads' quantisation noise is coloured and the model holds only its 2-9 kHz median
LINES_BAND_HZ = (3.0, 1000.0)
#: segments of the 0 V records compared by the stationarity test
STATIONARITY_SEGMENTS = 8
#: the largest rms of g(x) the twin (which has no g) is adequate to, as a fraction of the friction's
#: std along the rail: below it the force variation the twin meets is within 0.5 % of the rig's in rms
#: (sqrt(1 + 0.1^2) = 1.005). A tolerance on the model, not a noise bound: on the simulated rig g is
#: 0.5 % of the std (the method's own noise)
G_MAX_FRACTION = 0.1


def frf_check(name: str, H: np.ndarray, H_model: np.ndarray, H_std: np.ndarray, averages: int | None,
              parameters: tuple[str, ...]) -> A.Check:
    """The chi-square test of one fitted FRF (:func:`dsa_mj.measure.adequacy.frf_residual`)."""
    stat, threshold, p = A.frf_residual(H, H_model, H_std, averages, MODEL_REL_FLOOR)
    law = "chi2(2)/2" if averages is None else f"F(2, {2 * (averages - 1)})"
    sign = "<=" if stat <= threshold else ">"
    return A.Check(name=name, test=f"chi-square per degree of freedom of the residual over its standard "
                                   f"error ({H.size} lines, each {law} if the model is right)",
                   statistic=stat, threshold=threshold, p_value=p,
                   figure=f"residual {math.sqrt(stat):.3g}x its noise in rms (chi-square per line {stat:.3g} "
                          f"{sign} {threshold:.3g})",
                   meaning="the model does not explain the response", parameters=parameters)


def fine_checks(fine: FineResult, fs: float) -> list[A.Check]:
    """The fine FRF fit's check over the lines it fitted."""
    b = fine.fitted
    return [frf_check("fine FRF fit (u_f -> x_f)", fine.H[b], fine.model(fine.f_hz[b], fs), fine.H_std[b],
                      fine.averages, FINE_PARAMETERS)]


def coarse_checks(coarse: CoarseResult, fs: float) -> list[A.Check]:
    """The joint coarse fit's checks: its sliding FRF and (if measured) its FRF at rest."""
    sl, b = coarse.sliding, coarse.fitted
    out = [frf_check("coarse FRF fit, sliding (u_c -> x_c)", sl.H[b], coarse.sliding_model(sl.f_hz[b], fs),
                     sl.H_std[b], sl.averages, SLIDING_PARAMETERS)]
    if coarse.rest is not None:
        r = coarse.rest
        out.append(frf_check("coarse FRF fit, at rest (u_c -> x_c)", r.H, coarse.rest_model(r.f_hz, fs),
                             r.H_std, r.averages, REST_PARAMETERS))
    return out


def floor_checks(x_f: np.ndarray, x_c: np.ndarray, fs: float, floor: FloorResult,
                 chain: Chain) -> list[A.Check]:
    """The 0 V records' checks: lines above the fitted model's PSD, and stationarity."""
    return [floor_lines(floor, chain, fs), floor_stationarity(x_f, x_c, fs, floor)]


def _two_heads(results: list[tuple]) -> tuple[int, float]:
    """(the head with the smaller p, the Bonferroni p over both heads)."""
    i = int(np.argmin([r[2] for r in results]))
    return i, min(1.0, 2 * results[i][2])


def floor_lines(floor: FloorResult, chain: Chain, fs: float) -> A.Check:
    """The largest ratio of the measured PSD to the fitted model's in :data:`LINES_BAND_HZ`, both heads
    (the threshold at FALSE_ALARM / 2 each)."""
    f = floor.f_hz
    band = (f >= LINES_BAND_HZ[0]) & (f <= LINES_BAND_HZ[1])
    dof = A.welch_dof(floor.segments)
    level = math.exp(-A.log_psd_bias(dof))  # the log-PSD fit sits below the bins' mean level
    models = heads_psd(chain, floor.floor_params(), f[band], fs, floor.noise_psd_f, floor.noise_psd_c)
    res = [A.spectral_lines(P[band], Pm * level, dof, A.FALSE_ALARM / 2)
           for P, Pm in zip((floor.psd_f, floor.psd_c), models, strict=True)]
    i, p = _two_heads(res)
    ratio, threshold, _, j = res[i]
    head = ("x_f", "x_c")[i]
    sign = "<=" if ratio <= threshold else ">"
    return A.Check(name="floor: lines", test=f"largest Welch PSD bin over the fitted floor model's, "
                                             f"{LINES_BAND_HZ[0]:g}-{LINES_BAND_HZ[1]:g} Hz, x_f and x_c "
                                             f"(each bin chi2({dof:.3g})/{dof:.3g} if the model is right)",
                   statistic=ratio, threshold=threshold, p_value=p,
                   figure=f"a line at {f[band][j]:.4g} Hz in {head}, {ratio:.3g}x the floor model's PSD "
                          f"({sign} {threshold:.3g}x)",
                   meaning="a narrow-band disturbance the floor model lacks (periodic, or a transient's)",
                   parameters=FLOOR_PARAMETERS)


def floor_stationarity(x_f: np.ndarray, x_c: np.ndarray, fs: float, floor: FloorResult) -> A.Check:
    """Bartlett's test over :data:`STATIONARITY_SEGMENTS` segments of each record after the settling,
    each segment's degrees of freedom from the record's equivalent bandwidth (the threshold at
    FALSE_ALARM / 2 each head)."""
    skip = round(SETTLE_S * fs)
    k = STATIONARITY_SEGMENTS
    res = []
    for x, P in ((x_f, floor.psd_f), (x_c, floor.psd_c)):
        x = np.asarray(x[skip:], dtype=float)
        dof = A.equivalent_dof(P[1:], floor.f_hz[1] - floor.f_hz[0], (x.size // k) / fs)
        res.append((*A.variance_homogeneity(x, k, dof, A.FALSE_ALARM / 2), dof))
    i, p = _two_heads(res)
    B, threshold, _, spread, dof = res[i]
    head = ("x_f", "x_c")[i]
    sign = "<=" if B <= threshold else ">"
    return A.Check(name="floor: stationarity", test=f"Bartlett's statistic of the variances of {k} segments, "
                                                    f"x_f and x_c (chi2({k - 1}) if stationary)",
                   statistic=B, threshold=threshold, p_value=p,
                   figure=f"{head}'s variance changes {spread:.3g}x across {(x.size // k) / fs:.2g} s "
                          f"segments (Bartlett {B:.3g} {sign} {threshold:.3g}, {dof:.3g} degrees of freedom "
                          "each)",
                   meaning="a disturbance that comes and goes: the floor is not stationary",
                   parameters=FLOOR_PARAMETERS)


def friction_checks(fr: FrictionResult) -> list[A.Check]:
    """g(x)'s rms against :data:`G_MAX_FRACTION` of the friction's std, with the pitch of its largest
    line (cogging is periodic in x)."""
    g_rms = float(np.sqrt(np.mean(fr.g_N**2)))
    ratio = g_rms / fr.std_N if fr.std_N > 0 else math.inf
    k = _largest_line(fr.g_N)
    pitch = (fr.x_m[-1] - fr.x_m[0]) / k if k else math.nan
    sign = "<=" if ratio <= G_MAX_FRACTION else ">"
    return [A.Check(name="friction: direction-independent force",
                    test="rms of g(x) (half the sum of the forces out and back) over the friction's std "
                         "along the rail (a tolerance on the model: the twin has no g)",
                    statistic=ratio, threshold=G_MAX_FRACTION, p_value=math.nan,
                    figure=f"g(x) rms {g_rms:.3g} N, {100 * ratio:.3g} % of the friction's std "
                           f"{fr.std_N:.3g} N ({sign} {100 * G_MAX_FRACTION:g} %), largest at a "
                           f"{pitch * 1e3:.3g} mm pitch",
                    meaning="a force along the rail the twin lacks (cogging, a cable, a tilt)",
                    parameters=FRICTION_PARAMETERS)]


def _largest_line(g: np.ndarray) -> int:
    """Cycles over the record of g's largest periodogram line (Hann taper), 0 for a record too short."""
    if g.size < 8:
        return 0
    x = (g - g.mean()) * np.hanning(g.size)
    return int(np.argmax(np.abs(np.fft.rfft(x))[1:])) + 1
