"""What a compiled controller is: one numba step function of a fixed signature on two float arrays.

Every compiled loop of the project (the simulation's, dsa_mj/loop/compiled.py, and the rig's, over
the UDP link) calls a controller through this one interface, the paper's fused controllers
(dsa_mj/control/fused.py) and a user's own alike::

    status, u_f, u_c = step(coef, state, x_f, r, r_d, r_dd)

``coef``: the controller's coefficients (float64, C-contiguous, read only by convention);
``state``: its state (float64, C-contiguous, updated in place); x_f: y[n], the measured fine
position (m); r, r_d, r_dd: the reference and its derivatives at tick n (m, m/s, m/s^2). Returns
a :class:`CtrlStatus` and the command u[n] in V. A step that gets a non-finite input returns
BAD_INPUT and changes nothing; one whose command came out non-finite returns BAD_OUTPUT.

``step`` must be compiled with exactly :data:`STEP_SIGNATURE` (``@njit(STEP_SIGNATURE, cache=True)``):
the loops take it as a first-class function of type :data:`STEP_TYPE`, so that they are compiled
(and cached) once for every controller, and each controller's step once for every loop.

A controller offers its kernel through ``controller_kernel()`` (:class:`CompiledController`),
returning a :class:`ControllerKernel`: the step, the two arrays, and which state slots hold the
recorded signals r_c, xhat_c, sigma (``NO_SLOT``: not recorded, NaN in the record). No project
imports beyond the slot layouts: control and loops build on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numba import types

from dsa_mj.kernels.slots import Slots


class CtrlStatus(Slots):
    """What a controller's step returns first."""

    OK = "the command is valid"
    BAD_INPUT = "a non-finite measurement or reference: nothing changed"
    BAD_OUTPUT = "a non-finite command: the state is corrupt"


#: the signature every compiled controller step has: (coef, state, x_f, r, r_d, r_dd) -> (status, u_f, u_c)
STEP_SIGNATURE = types.Tuple((types.int64, types.float64, types.float64))(
    types.float64[::1], types.float64[::1], types.float64, types.float64, types.float64, types.float64)
#: the first-class function type the compiled loops take a step as
STEP_TYPE = types.FunctionType(STEP_SIGNATURE)
#: a recorded signal the controller does not have
NO_SLOT = -1


@dataclass(frozen=True)
class ControllerKernel:
    """A compiled controller: ``step`` (compiled with :data:`STEP_SIGNATURE`), its ``coef`` and
    ``state`` arrays (float64, C-contiguous; ``state`` is the controller's own, updated in place),
    and the state slots of the recorded signals r_c (m), xhat_c (m), sigma (``NO_SLOT``: none)."""

    step: object
    coef: np.ndarray
    state: np.ndarray
    slot_r_c: int = NO_SLOT
    slot_xhat_c: int = NO_SLOT
    slot_sigma: int = NO_SLOT

    def __post_init__(self) -> None:
        for name in ("coef", "state"):
            a = getattr(self, name)
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1
                    and a.flags.c_contiguous):
                raise TypeError(f"ControllerKernel.{name} must be a 1-D C-contiguous float64 array")
        for name in ("slot_r_c", "slot_xhat_c", "slot_sigma"):
            i = getattr(self, name)
            if not (i == NO_SLOT or 0 <= i < len(self.state)):
                raise ValueError(f"ControllerKernel.{name} = {i} is not a slot of the state "
                                 f"(0..{len(self.state) - 1}) or NO_SLOT")

    @property
    def recorded_slots(self) -> np.ndarray:
        """[slot_r_c, slot_xhat_c, slot_sigma] as an int64 array (what the compiled loops take)."""
        return np.array([self.slot_r_c, self.slot_xhat_c, self.slot_sigma], dtype=np.int64)


@runtime_checkable
class CompiledController(Protocol):
    """A controller the compiled loops can run: ``controller_kernel()`` returns its kernel (or None:
    run it on the Python engine). ``reset(x_f0)`` sets the kernel's ``state`` in place."""

    def controller_kernel(self) -> ControllerKernel | None: ...
