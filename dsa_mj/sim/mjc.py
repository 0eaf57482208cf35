"""MuJoCo's C library for compiled (numba) code: ``mj_step`` callable from a jitted kernel.

The Python bindings cost about 1 us per ``mujoco.mj_step`` call; the compiled plant kernel
(``plant_step`` in dsa_mj/sim/plant.py) calls the C function directly, on the addresses of the same
``MjModel`` / ``MjData`` the bindings own (``model._address``, ``data._address``), so the Python
objects and the kernel always see one state.

The symbols come from the ``libmujoco`` that the ``mujoco`` package loaded (same file, same handle,
so the same globals). Loading it into LLVM's symbol table by name (not by address) keeps the
jitted kernels cacheable across processes.
"""

from __future__ import annotations

import ctypes
import glob
import os

import llvmlite.binding as llvm
import mujoco
from numba import types


def _library_path() -> str:
    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not found:
        raise ImportError(f"libmujoco not found beside the mujoco package ({mujoco.__file__})")
    return found[-1]


LIBRARY = _library_path()
llvm.load_library_permanently(LIBRARY)
_lib = ctypes.CDLL(LIBRARY)

#: ``void mj_step(const mjModel* m, mjData* d)`` for jitted code; pass ``model._address``, ``data._address``.
mj_step = types.ExternalFunction("mj_step", types.void(types.uintp, types.uintp))


def disable_profiler_clock() -> None:
    """Clear ``mjcb_time``, MuJoCo's profiler clock callback, for the whole process.

    The bindings install a clock callback when they load (so that ``data.timer`` accumulates
    durations); MuJoCo then reads the clock ~20 times per ``mj_step``, about 0.9 us of a 5.2 us
    step for this model (measured with perf). Nothing in dsa-mj reads ``data.timer`` durations
    (their counts stay valid); a new ``MjData`` does not install it again.
    """
    ctypes.c_void_p.in_dll(_lib, "mjcb_time").value = None
