"""The errors a 20 kHz controller raises for non-finite signals (one wording for every controller).

A controller's ``step`` raises ``non_finite_input(...)`` for a NaN or infinite measurement or
reference (before any state changes) and ``non_finite_command(...)`` when its command came out
non-finite (its state is then corrupt). The loop stops on either with the message as its reason
(dsa_mj.loop, StopReason.NON_FINITE); the compiled loop words its stop with the same functions.
"""

from __future__ import annotations

import math


def non_finite_input(n: int, x_f: float, r: float, r_d: float, r_dd: float) -> ValueError:
    """The error for step n's non-finite inputs: measured x_f (m), r, r', r'' (m, m/s, m/s^2)."""
    bad = [f"{k}={v!r}" for k, v in (("x_f", x_f), ("r", r), ("r_d", r_d), ("r_dd", r_dd))
           if not math.isfinite(v)]
    return ValueError(f"controller input at step {n} is not finite: {', '.join(bad)}")


def non_finite_command(n: int, u_f: float, u_c: float) -> ValueError:
    """The error for a non-finite command (V) computed at step n."""
    return ValueError(f"controller produced a non-finite command at step {n} (u_f={u_f!r}, u_c={u_c!r}); "
                      "its state is corrupt: reset() it")
