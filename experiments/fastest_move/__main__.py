"""``python -m experiments.fastest_move``: the study fastest_move (see its package)."""

from experiments.common import main_for

main_for("fastest_move")
