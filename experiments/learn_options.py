"""The options of ``dsa-mj learn MOVE`` (experiments/learn.py), light to import: the command line's
parser reads them without loading the learning."""

from __future__ import annotations

from dataclasses import dataclass

from experiments.common import RunOptions

#: the learning gain and the Q filter's cutoff the learning starts from (dsa_mj/learn/ilc.py)
DEFAULT_GAIN = 0.9
DEFAULT_Q_CUTOFF_HZ = 3000.0

DESCRIPTION = """\
Learn a feedforward for one move by iterative learning control. MOVE (tr1, tr2 or a move file) runs
--trials times on the same rig (the simulated rig: its friction map and disturbances the same every
trial, its floor and sensor noise new; with --rig HOST:PORT --arm a lab rig through the driver, reset
and re-homed between trials, under the safety supervisor). Before the first trial the learning filter
is designed from the model (the design's parameters: the rig's own, or --design-config, e.g. a
calibrated twin) and its convergence checked; one that cannot converge is refused and nothing moves.
After each trial the table on u_f and u_c is updated (a Q-filtered norm-optimal step). Writes
OUT/learn/feedforward.npz (the best trial's table) and OUT/learn/result.json (sim.trials: per trial
the error in motion and its rms); dsa-mj run fast_positioning --feedforward FILE applies the table."""


@dataclass
class LearnOptions(RunOptions):
    """``dsa-mj learn MOVE``: the move (tr1, tr2, or a move file), the trials, the learning gain and
    the Q filter's cutoff."""

    move: str = "tr1"
    trials: int = 10
    gain: float = DEFAULT_GAIN
    q_cutoff_hz: float = DEFAULT_Q_CUTOFF_HZ
