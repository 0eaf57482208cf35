"""The record's row of one tick, as the compiled loops write it: the simulation's
(dsa_mj/loop/compiled.py) and the lab rig's (hw/rigloop.py), one layout for both.

``out`` is (len(:class:`~dsa_mj.loop.signals.Signal`), ticks), ``extra_out`` (len(extra_slots), ticks);
``cst`` is the controller's state after its step, ``slots`` the state slots of its recorded signals
(layout :class:`Recorded`, ``NO_SLOT``: NaN in the record).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsa_mj.control.kernel import NO_SLOT
from dsa_mj.kernels.slots import Slots
from dsa_mj.loop.signals import Signal


class Recorded(Slots):
    """``slots``: the controller's state slots of the recorded signals (``NO_SLOT``: NaN)."""

    R_C = "the slot of r_c, m"
    XHAT_C = "the slot of xhat_c, m"
    SIGMA = "the slot of sigma"


@njit(nogil=True, cache=True, inline="always")
def write_row(out, extra_out, n, cst, slots, extra_slots, r, x_f_meas, x_f, x_c, u_f, u_c):
    """Row n: r[n], y[n] (x_f_meas, the interferometer's count; x_f, the lens's true position: the
    same on a lab rig), x_c, the controller's recorded and declared signals, the command u[n] the
    rig applies over tick n (V), lock and supervisor flags up."""
    s_r_c, s_xhat_c, s_sigma = slots[Recorded.R_C], slots[Recorded.XHAT_C], slots[Recorded.SIGMA]
    out[Signal.r, n] = r
    out[Signal.r_c, n] = cst[s_r_c] if s_r_c != NO_SLOT else np.nan
    out[Signal.x_f_meas, n] = x_f_meas
    out[Signal.x_f, n] = x_f
    out[Signal.x_c, n] = x_c
    out[Signal.xhat_c, n] = cst[s_xhat_c] if s_xhat_c != NO_SLOT else np.nan
    out[Signal.e, n] = r - x_f_meas
    out[Signal.rel, n] = x_f - x_c
    out[Signal.u_f, n] = u_f
    out[Signal.u_c, n] = u_c
    out[Signal.sigma, n] = cst[s_sigma] if s_sigma != NO_SLOT else np.nan
    out[Signal.lock_f, n] = 1.0
    out[Signal.supervisor_ok, n] = 1.0
    for i in range(extra_slots.shape[0]):
        extra_out[i, n] = cst[extra_slots[i]]
