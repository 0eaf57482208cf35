"""References: the paper's moves Tr1-Tr3 and ruckig's time-optimal moves."""
