"""The learning loop over trials of one move, shared by ``dsa-mj learn`` (experiments/learn.py) and
``dsa-mj run fastest_move --learn`` (experiments/fastest_move): the filter designed from the model,
then trial after trial the table f_{j+1} = Q (f_j - L e_j), clipped to the amplifiers' ranges.

What a trial is (a run on the simulated rig, through the lab rig's driver, ...) is the caller's:
``run(j, feedforward)`` returns the trial's loop result, and :func:`trials` yields each one with the
table it ran with, so the caller judges it (and may stop: then no further trial runs).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from dsa_mj.learn import ilc
from dsa_mj.learn.model import measure_responses
from dsa_mj.loop.feedforward import ROW_C, ROW_F, Feedforward
from dsa_mj.params import RigParams
from dsa_mj.trajectory.moves import Trajectory

#: how long before the move the table may act (anticipating the move's first errors), s
LEAD_S = 0.01


def learning_filter(design_params: RigParams, controller: Callable[[], Any], traj: Trajectory,
                    record_s: float, gain: float, q_cutoff_hz: float, seed: int = 0,
                    progress: Callable[[str], None] | None = None,
                    ) -> tuple[ilc.LearningFilter, ilc.Responses]:
    """(the learning filter, the model's responses) for ``traj`` on records of ``record_s``:
    the model's impulse responses (dsa_mj/learn/model.py, ``controller()`` a fresh controller per
    run), then :func:`ilc.design`; ilc.LearningDesignError if it cannot converge."""
    responses = measure_responses(design_params, controller, traj, record_s, seed=seed, progress=progress)
    n_ticks = round(record_s * design_params.fs_hz)
    return ilc.design(responses, n_ticks, gain=gain, q_cutoff_hz=q_cutoff_hz), responses


def amplifier_limits(params: RigParams) -> np.ndarray:
    """(2, 1): the table's bound per row (u_f, u_c), V: the amplifiers' ranges."""
    out = np.zeros((2, 1))
    out[ROW_F, 0], out[ROW_C, 0] = params.fine.u_max_V, params.coarse.u_max_V
    return out


def trials(run: Callable[[int, Feedforward], Any], filt: ilc.LearningFilter, n_trials: int,
           traj: Trajectory, limits_V: np.ndarray, lead_s: float = LEAD_S,
           first: int = 0) -> Iterator[tuple[int, np.ndarray, Any]]:
    """Run the learning: yields (j, f, res) for j = first .. first + n_trials - 1, f (2, ticks) V the
    table trial j ran with (zero for the first), res what ``run(j, Feedforward(f))`` returned (a
    loop result: its ``e`` is learned from). The next table is learned after the caller's turn (it
    may stop the loop then: nothing more runs), from the error from ``lead_s`` before the move's
    start on to the record's end (the move, its stop and the settling), clipped to ``limits_V``
    (:func:`amplifier_limits`)."""
    fs = filt.fs_hz
    f = np.zeros((2, filt.n_ticks))
    start = round(traj.t0_s * fs)  # learned from the move's start on (experiments/learn.py's docstring)
    lead = round(lead_s * fs)
    for j in range(first, first + n_trials):
        res = run(j, Feedforward(fs, f[ROW_F], f[ROW_C]))
        yield j, f, res
        f = np.clip(filt.update(f, res["e"], start, lead), -limits_V, limits_V)
