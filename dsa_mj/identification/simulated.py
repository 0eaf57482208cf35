"""Identification on the simulated rig: open-loop records, frequency responses, the push test.

Open loop (Fig. 5): :func:`record_open_loop` records x_f with both actuators off.

Frequency responses, as a network analyser measures them (:func:`steady_state_frf`): the multisine
of dsa_mj/measure/excitation.py (lines on the FFT grid of one period, Schroeder phases) drives one
input of the plant; after the transient has died, the DFT of whole periods gives the response at
each line with no leakage (dsa_mj.measure.frf.periodic_frf). Inputs are held over each tick (the
DAC's zero-order hold) and outputs sampled at the ticks, so the answer is the sampled-data response
from u[n] to y[n].

The push test (Sec. 3.4, Fig. 6): :func:`breakaway_force`.
"""

from __future__ import annotations

import numpy as np

from dsa_mj.measure.excitation import Lines, multisine
from dsa_mj.measure.frf import periodic_frf
from dsa_mj.sim.plant import Plant

INPUTS = ("u_f", "u_c")
OUTPUTS = ("x_f", "x_c")


def record_open_loop(plant: Plant, n: int, x_c0: float, rec=None) -> np.ndarray:
    """x_f measured over n ticks from rest at x_c0 (m) with u_f = u_c = 0, m, shape (n,).

    rec: a recorder (``dsa_mj.record.RunRecorder``) or None; each tick is appended as a row of the
    loop's signals (dsa_mj.loop.SIGNALS: r, r_c, x_f_meas, x_f, x_c, xhat_c, e, rel, u_f, u_c,
    sigma, lock_f, supervisor_ok), with nan for what has no meaning without a controller; r is the
    rest position x_c0 the stage starts at, so e = r - x_f is x_f's excursion from it (Fig. 5(a)).
    """
    x = np.empty(n)
    nan = float("nan")
    y = plant.reset(x_c0=x_c0)
    for i in range(n):
        x[i] = y.x_f
        if rec is not None:
            t = plant.truth
            rec.append(i, (x_c0, nan, y.x_f, t.x_f, t.x_c, nan, x_c0 - y.x_f, t.x_f - t.x_c, 0.0, 0.0, nan,
                           1.0 if y.lock_f else 0.0, 1.0))
        y = plant.step(0.0, 0.0)
    return x


def steady_state_frf(
    plant: Plant,
    input_name: str,
    output_name: str,
    freqs_hz: np.ndarray,
    period_s: float,
    amplitude: float,
    settle_periods: int = 2,
    average_periods: int = 1,
    bias_V: float = 0.0,
    detrend: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Response (output / input, m/V) at the FFT lines nearest ``freqs_hz``.

    plant: reset by the caller (the initial state is where the measurement starts).
    period_s: multisine period; lines are multiples of 1/period_s. amplitude: V per line.
    bias_V: constant added to the excited input. detrend: remove a linear trend per period
    (for a free mass whose mean velocity is not zero). Returns (f_lines, H).
    Ground truth (not the quantised measurement) is used: this is a model-fidelity tool.
    """
    if input_name not in INPUTS or output_name not in OUTPUTS:
        raise ValueError(f"input in {INPUTS}, output in {OUTPUTS}")
    n = round(period_s * plant.fs)
    lines = Lines.nearest(plant.fs, n, freqs_hz)
    u = multisine(lines, amplitude)
    total = (settle_periods + average_periods) * n + 1  # +1: the tick that closes the last period
    y = np.empty(total)
    fine = input_name == "u_f"
    for i in range(total):
        v = u[i % n] + bias_V
        plant.step(v, 0.0) if fine else plant.step(0.0, v)
        t = plant.truth
        y[i] = t.x_f if output_name == "x_f" else t.x_c
    # y[i] is the output at tick i+1 while u[i] acted over tick i: y at tick j is y[j-1]
    start = settle_periods * n
    y_ticks = y[start - 1: total - 1]  # ticks start .. start + average_periods*n
    # detrend: a free mass drifts at constant speed; the drift over a whole period is exactly
    # y[j+n] - y[j] (the periodic part cancels), so it is removed without touching the rest
    frf = periodic_frf(np.resize(u, y_ticks.size), y_ticks, lines, skip=0, detrend=detrend)
    return frf.f_hz, frf.H


def breakaway_force(
    plant: Plant,
    x_c0: float,
    rate_N_per_s: float = 400.0,
    v_threshold_m_per_s: float = 2e-5,
    f_limit_N: float | None = None,
) -> float:
    """The paper's push test (Sec. 3.4): motor off, a force ramp on the carriage at x_c0 (m),
    the force (N) at the moment the carriage starts sliding.

    Sliding starts when the bearing's rolling elements (the friction dof, not the elastic
    pre-sliding contact) exceed ``v_threshold_m_per_s``. A gauge with that threshold reads high by
    about sqrt(2 m_c v_threshold rate) (0.8 % of 19 N at the defaults). Returns nan if the carriage
    has not slid by ``f_limit_N`` (default: the force the rig's motor can deliver,
    ``RigParams.coarse_force_N``, which every breakaway plus cogging is below: check_consistency).
    """
    if f_limit_N is None:
        f_limit_N = plant.params.coarse_force_N
    plant.reset(x_c0=x_c0)
    dF = rate_N_per_s / plant.fs
    i_slip = plant.slip_dof
    qvel = plant.data.qvel
    n = 0
    try:
        while n * dF < f_limit_N:
            force = n * dF
            plant.push(force)
            plant.step(0.0, 0.0)
            if abs(qvel[i_slip]) > v_threshold_m_per_s:
                return force
            n += 1
        return float("nan")
    finally:
        plant.push(0.0)
