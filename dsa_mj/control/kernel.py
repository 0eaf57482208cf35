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
returning a :class:`ControllerKernel`: the step, the two arrays, which state slots hold the
recorded signals r_c, xhat_c, sigma (``NO_SLOT``: not recorded, NaN in the record), which hold
the command as applied (its estimator's input; the rig loop corrects them when the rig held its
outputs), and the controller's own extra signals (``extra_signals``: (name, unit, state slot)
each, recorded in ``LoopResult.controller_signals``). How to write one: docs/compiled-controller.md.
No project imports beyond the slot layouts: control and loops build on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numba import types
from numba.core.dispatcher import Dispatcher

from dsa_mj.kernels.slots import Slots


class CtrlStatus(Slots):
    """What a controller's step returns first."""

    OK = "the command is valid"
    BAD_INPUT = "a non-finite measurement or reference: nothing changed"
    BAD_OUTPUT = "a non-finite command: the state is corrupt"


#: the signature every compiled controller step has: (coef, state, x_f, r, r_d, r_dd) -> (status, u_f, u_c)
STEP_SIGNATURE = types.Tuple((types.int64, types.float64, types.float64))(
    types.float64[::1], types.float64[::1], types.float64, types.float64, types.float64, types.float64)
#: :data:`STEP_SIGNATURE` as people read it
STEP_SIGNATURE_TEXT = ("(coef: float64[::1], state: float64[::1], x_f, r, r_d, r_dd: float64) "
                       "-> (int64, float64, float64)")
#: the first-class function type the compiled loops take a step as
STEP_TYPE = types.FunctionType(STEP_SIGNATURE)
#: a recorded signal the controller does not have
NO_SLOT = -1


@dataclass(frozen=True)
class ControllerKernel:
    """A compiled controller: ``step`` (compiled with :data:`STEP_SIGNATURE`), its ``coef`` and
    ``state`` arrays (float64, C-contiguous; ``state`` is the controller's own, updated in place),
    the state slots of the recorded signals r_c (m), xhat_c (m), sigma (``NO_SLOT``: none), and
    ``extra_signals``: the controller's own signals, ``(name, unit, state slot)`` each, read from
    the state after every step and recorded (``LoopResult.controller_signals[name]``, SI units).

    A bad kernel is refused here in one line (TypeError or ValueError): a step that is not a numba
    dispatcher compiled for STEP_SIGNATURE, arrays of another type or layout, slots out of range,
    extra signals that are not (identifier, unit, slot) or that repeat a name.
    """

    step: object
    coef: np.ndarray
    state: np.ndarray
    slot_r_c: int = NO_SLOT
    slot_xhat_c: int = NO_SLOT
    slot_sigma: int = NO_SLOT
    extra_signals: tuple[tuple[str, str, int], ...] = ()
    #: the state slots of u_f[n] and u_c[n] as the next step takes them to have been applied (its
    #: estimator's input); a loop that knows the rig applied something else (the rig loop catching
    #: up after a stall: the target held its outputs) writes what the rig applied there. NO_SLOT: none
    slot_u_f_applied: int = NO_SLOT
    slot_u_c_applied: int = NO_SLOT

    def __post_init__(self) -> None:
        check_step(self.step)
        for name in ("coef", "state"):
            a = getattr(self, name)
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1
                    and a.flags.c_contiguous):
                got = (f"{a.dtype} {a.ndim}-D{'' if a.flags.c_contiguous else ' non-contiguous'}"
                       if isinstance(a, np.ndarray) else type(a).__name__)
                raise TypeError(f"ControllerKernel.{name} must be a 1-D C-contiguous float64 array, "
                                f"got {got}")
        for name in ("slot_r_c", "slot_xhat_c", "slot_sigma", "slot_u_f_applied", "slot_u_c_applied"):
            self._check_slot(name, getattr(self, name), allow_none=True)
        extra = tuple(tuple(e) for e in self.extra_signals)
        object.__setattr__(self, "extra_signals", extra)
        for e in extra:
            if not (len(e) == 3 and isinstance(e[0], str) and e[0].isidentifier() and isinstance(e[1], str)):
                raise ValueError(f"ControllerKernel.extra_signals: {e!r} is not (name, unit, state slot) "
                                 "with an identifier name and a unit string")
            self._check_slot(f"extra_signals[{e[0]!r}]", e[2], allow_none=False)
        names = [e[0] for e in extra]
        if len(set(names)) != len(names):
            raise ValueError(f"ControllerKernel.extra_signals repeats a name: {names}")

    def _check_slot(self, what: str, i: object, allow_none: bool) -> None:
        ok = isinstance(i, (int, np.integer)) and not isinstance(i, bool) and (
            (allow_none and i == NO_SLOT) or 0 <= i < len(self.state))
        if not ok:
            raise ValueError(f"ControllerKernel.{what} = {i!r} is not a slot of the state "
                             f"(0..{len(self.state) - 1}){' or NO_SLOT' if allow_none else ''}")

    @property
    def recorded_slots(self) -> np.ndarray:
        """[slot_r_c, slot_xhat_c, slot_sigma] as an int64 array (what the compiled loops take)."""
        return np.array([self.slot_r_c, self.slot_xhat_c, self.slot_sigma], dtype=np.int64)

    @property
    def applied_slots(self) -> np.ndarray:
        """[slot_u_f_applied, slot_u_c_applied] as an int64 array (what the compiled rig loop takes)."""
        return np.array([self.slot_u_f_applied, self.slot_u_c_applied], dtype=np.int64)

    @property
    def extra_slots(self) -> np.ndarray:
        """The state slots of :attr:`extra_signals`, in order, as an int64 array."""
        return np.array([e[2] for e in self.extra_signals], dtype=np.int64)


def check_step(step: object) -> None:
    """Raise a one-line TypeError unless ``step`` is a numba dispatcher compiled for
    :data:`STEP_SIGNATURE` (what the compiled loops can call as a :data:`STEP_TYPE`)."""
    name = getattr(step, "__name__", type(step).__name__)
    if not isinstance(step, Dispatcher):
        raise TypeError(f"ControllerKernel.step ({name}) is not a numba function: compile it with "
                        "@njit(STEP_SIGNATURE, cache=True) (dsa_mj.control.kernel)")
    overload = step.overloads.get(tuple(STEP_SIGNATURE.args))
    if overload is None or overload.signature.return_type != STEP_SIGNATURE.return_type:
        have = ", ".join(str(s) for s in step.nopython_signatures) or "none"
        raise TypeError(f"ControllerKernel.step ({name}) is not compiled for STEP_SIGNATURE "
                        f"{STEP_SIGNATURE_TEXT} (it has: {have}): use @njit(STEP_SIGNATURE, cache=True)")


#: the members by which a controller's class declares what its kernel does (FusedController's
#: ``kernel_arrays`` included): one defined below them overrides what the compiled loops run
DECLARATIONS = ("controller_kernel", "kernel_arrays")


def kernel_of(controller: object) -> ControllerKernel | str:
    """The kernel the compiled loops run for ``controller``, or why there is none (one clause).

    The declaration is read from the controller's class, so a wrapper that forwards attributes
    (``__getattr__``) runs on the Python engine, its own ``step`` included. A class that defines
    ``step`` below the class that declares its kernel (:data:`DECLARATIONS`) would have the loop
    bypass that ``step``: refused too (define ``controller_kernel`` beside it; None: the Python
    engine). A bad kernel raises (:class:`ControllerKernel`'s one-line errors).
    """
    cls = type(controller)
    name = cls.__name__
    if not callable(getattr(cls, "controller_kernel", None)):
        return (f"the controller ({name}) is not compiled: its class has no controller_kernel() "
                "(dsa_mj.control.kernel.CompiledController)")
    kernel = controller.controller_kernel()
    if kernel is None:
        return f"{name}.controller_kernel() is None: it runs on the Python engine"
    if not isinstance(kernel, ControllerKernel):
        return f"{name}.controller_kernel() returned a {type(kernel).__name__}, not a ControllerKernel"
    step_owner = _definer(cls, "step")
    owners = [k for k in (_definer(cls, d) for d in DECLARATIONS) if k is not None]
    declarer = min(owners, key=cls.__mro__.index)  # the most derived declaration
    if step_owner is not None and step_owner is not declarer and issubclass(step_owner, declarer):
        return (f"{step_owner.__name__} overrides step below {declarer.__name__}, which declares the kernel: "
                f"define controller_kernel() in {step_owner.__name__} too (None: run on the Python engine)")
    return kernel


def _definer(cls: type, member: str) -> type | None:
    """The class of ``cls.__mro__`` that defines ``member`` (None: none does)."""
    return next((k for k in cls.__mro__ if member in vars(k)), None)


@runtime_checkable
class CompiledController(Protocol):
    """A controller the compiled loops can run: ``controller_kernel()`` returns its kernel (or None:
    run it on the Python engine). ``reset(x_f0)`` sets the kernel's ``state`` in place."""

    def controller_kernel(self) -> ControllerKernel | None: ...
