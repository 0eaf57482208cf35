"""The options of ``dsa-mj learn MOVE`` and ``dsa-mj repeat MOVE`` (experiments/learn.py,
experiments/repeat.py), light to import: the command line's parser reads them without loading the
learning."""

from __future__ import annotations

from dataclasses import dataclass

from experiments.common import RunOptions

#: the moves by name (fast_positioning's runs), and the run a move file's move is (its trajectory_run)
MOVE_NAMES = ("tr1", "tr2")
MOVE_FILE_RUN = "move"
#: the learning gain and the Q filter's cutoff the learning starts from (dsa_mj/learn/ilc.py)
DEFAULT_GAIN = 0.7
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


REPEAT_DESCRIPTION = """\
Run one move --trials times on the same rig and split what it does into the part that repeats (the
mean over the trials, tick by tick) and the part that does not (their spread): of r - x_f, u_f, u_c
and x_f - x_c. MOVE: tr1, tr2 or a move file, on fast_positioning's record. The simulated rig keeps
its identity (friction map, cogging, disturbances) and draws new floor and sensor noise each trial;
a lab rig (--rig HOST:PORT --arm) is reset and re-homed between trials. --feedforward FILE runs
every trial with a learned table. Writes OUT/repeat/result.json (the rms of each part, over the
record and in motion) and OUT/repeat/repeat.npz (the mean and the spread per tick, SI units)."""


@dataclass
class MoveOptions(RunOptions):
    """A move run ``trials`` times: tr1, tr2, or a move file (``dsa-mj repeat MOVE``)."""

    move: str = "tr1"
    trials: int = 10

    @property
    def run_name(self) -> str:
        """The run the move is in fast_positioning (tr1, tr2; a move file's: "move"): what a learned
        table names (dsa_mj/loop/feedforward.py)."""
        return self.move if self.move in MOVE_NAMES else MOVE_FILE_RUN


@dataclass
class LearnOptions(MoveOptions):
    """``dsa-mj learn MOVE``: the move and its trials, the learning gain and the Q filter's cutoff."""

    gain: float = DEFAULT_GAIN
    q_cutoff_hz: float = DEFAULT_Q_CUTOFF_HZ
