"""Learning from repetition: iterative learning control of a repeated move (ilc: the law, its
filter and convergence check; model: the responses it is designed from; trials: the loop over
trials that learn and fastest_move --learn share)."""
