"""The response of the errors to the feedforward, measured on the model: what the learning filter is
designed from (dsa_mj/learn/ilc.py).

The model is the twin without randomness: the MuJoCo plant of the design's parameters (the rig's
own, or the calibrated ones) with no floor, no sensor noise, no quantisation and no friction (the
friction map is the rig's identity, not the model's: the learning must find it), in the same closed
loop (the same controller, the same move, the same record). Three runs: one without feedforward,
one with impulses on u_f, one with impulses on u_c. The impulses (one tick each, random signs,
``window`` ticks apart, along the whole record: at rest, accelerating, cruising, stopping) give one
response per impulse, h[m, i, k] = (e_i with impulses on k - e_i without) / a_m over the ``window``
ticks after impulse m, for the error e = r - x_f. The loop is not
time-invariant along a move, so the learning filter is designed from their mean and checked against
each (dsa_mj/learn/ilc.py, :func:`~dsa_mj.learn.ilc.design`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from dsa_mj.learn.ilc import Responses
from dsa_mj.loop import LoopLimits, run_loop
from dsa_mj.loop.feedforward import Feedforward
from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import Trajectory

#: how long each impulse's response is followed, s (the coarse loop settles in ~50 ms)
WINDOW_S = 0.1
#: the impulses' size on u_f and u_c, V (one tick each: linear, well inside the amplifiers' range)
IMPULSE_V = (0.05, 0.5)
#: where the first impulse falls, ticks after the record's start
FIRST_TICK = 20


def model_plant(params: RigParams) -> Any:
    """The model rig: the MuJoCo plant of ``params`` without floor, noise, quantisation or friction."""
    from dsa_mj.sim.plant import Plant, PlantOptions

    return Plant(params, seed=0, options=PlantOptions(floor=False, friction=False, sensor_noise=False,
                                                      quantise=False))


def measure_responses(params: RigParams, controller: Callable[[], Any], trajectory: Trajectory,
                      duration_s: float, seed: int = 0,
                      progress: Callable[[str], None] | None = None) -> Responses:
    """The model's impulse responses (see the module docstring) for ``controller()`` (a fresh
    controller per run) on ``trajectory`` over ``duration_s``; ``seed`` draws the impulses' signs."""
    fs = params.fs_hz
    n_ticks = round(duration_s * fs)
    window = round(WINDOW_S * fs)
    starts = np.arange(FIRST_TICK, n_ticks - window + 1, window)
    if starts.size == 0:
        raise ValueError(f"a {duration_s:g} s record is shorter than one impulse response ({WINDOW_S:g} s)")
    signs = np.random.default_rng(seed).choice((-1.0, 1.0), size=(2, starts.size))
    limits = LoopLimits.from_rig(params)

    def run(f: np.ndarray | None) -> np.ndarray:
        ff = None if f is None else Feedforward(fs, f[0], f[1])
        res = run_loop(model_plant(params), controller(), trajectory, duration_s, limits, feedforward=ff)
        if not res.completed:
            raise ValueError(f"the model's run stopped ({res.message}): no response to learn from")
        return res["e"]

    base = run(None)
    h = np.zeros((starts.size, 2, window))
    for k in range(2):
        if progress is not None:
            progress(f"the model's response to impulses on {('u_f', 'u_c')[k]} ({starts.size} impulses)")
        f = np.zeros((2, n_ticks))
        f[k, starts] = signs[k] * IMPULSE_V[k]
        d = run(f) - base
        for m, n0 in enumerate(starts):
            h[m, k] = d[n0:n0 + window] / (signs[k, m] * IMPULSE_V[k])
    return Responses(fs_hz=fs, h=h)


def tail_fraction(responses: Responses, tail: float = 0.2) -> float:
    """The largest share of a mean response's energy in the last ``tail`` of the window (a response
    that has not died out by the window's end is truncated: the check reports it)."""
    h = responses.mean
    w = responses.window
    n_tail = max(1, math.ceil(tail * w))
    total = (h ** 2).sum(axis=-1)
    part = (h[..., -n_tail:] ** 2).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, part / total, 0.0)
    return float(share.max())
