"""What the loop needs of a controller, checked before a run starts, so that a controller without
one of them is refused in one line naming what is missing, not with an AttributeError deep in the
loop's first tick.

The members are read from the one declaration of the interface, the protocol
:class:`dsa_mj.loop.signals.Controller`: its methods (``reset``, ``step``) and the float signals
it records each tick (``r_c``, ``sigma``, ``xhat_c``).
"""

from __future__ import annotations

import math
from typing import Any

from dsa_mj.loop.signals import Controller

#: the methods the loop calls, and the float attributes it records after each step
METHODS: tuple[str, ...] = tuple(n for n, v in vars(Controller).items()
                                 if callable(v) and not n.startswith("_"))
SIGNALS: tuple[str, ...] = tuple(Controller.__annotations__)
#: how the interface reads in a message
INTERFACE = (f"reset(x_f0), step(x_f, r, r_d, r_dd) -> (u_f, u_c) (metres in, volts out) and the float "
             f"attributes {', '.join(SIGNALS)}")


class ControllerInterfaceError(TypeError):
    """A controller without a member the loop needs (one line naming it)."""


def missing_members(controller: Any) -> list[str]:
    """The members of :data:`METHODS` (not callable or absent) and :data:`SIGNALS` (absent, or not
    a real number) ``controller`` lacks, in that order."""
    missing = [f"{m}()" for m in METHODS if not callable(getattr(controller, m, None))]
    for name in SIGNALS:
        value = getattr(controller, name, None)
        if isinstance(value, bool) or not _real(value):
            missing.append(name)
    return missing


def _real(value: Any) -> bool:
    """A numpy scalar or anything float() takes without loss (not a str, not an array)."""
    if isinstance(value, (str, bytes)) or value is None:
        return False
    try:
        return isinstance(float(value), float) and getattr(value, "ndim", 0) == 0
    except (TypeError, ValueError):
        return False


def check_controller(controller: Any, who: str | None = None) -> None:
    """Raise :class:`ControllerInterfaceError` (one line) if ``controller`` lacks a member the loop
    needs; ``who`` names it in the message (default: its class)."""
    missing = missing_members(controller)
    if missing:
        name = who or f"the controller {type(controller).__name__}"
        raise ControllerInterfaceError(f"{name} has no {', '.join(missing)}: the loop needs {INTERFACE}")


def is_finite_command(u: Any) -> bool:
    """Is ``u`` what ``step`` must return: a pair of finite real numbers (u_f, u_c) in V?"""
    try:
        u_f, u_c = u
    except (TypeError, ValueError):
        return False
    return all(_real(v) and not isinstance(v, bool) and math.isfinite(float(v)) for v in (u_f, u_c))
