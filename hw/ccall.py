"""C functions callable from numba kernels by their symbol name, so that the kernels can be cached.

A ctypes function object in a jitted kernel is a "dynamic global": numba then refuses to cache the
kernel, and every process compiles it again (15-80 s for the rig loop on a 2-core VM). A call by
symbol name is resolved when the cached code is loaded, so it caches: :func:`c_function` declares
one, with its C signature in numba types; an argument declared :data:`PTR` takes a numpy array (its
data pointer is passed). The libraries beyond the C library are loaded for the JIT once, here
(:func:`load_library`).
"""

from __future__ import annotations

import ctypes.util

import llvmlite.binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

#: an argument that is a pointer: give the kernel's numpy array (its data is passed)
PTR = types.voidptr


def load_library(name: str, fallback: str | None = None) -> None:
    """Make the shared library ``name`` (as ctypes.util.find_library names it) visible to the JIT."""
    path = ctypes.util.find_library(name) or fallback
    if path is None:
        raise OSError(f"the C library {name!r} is not installed")
    llvm.load_library_permanently(path)


def c_function(symbol: str, restype, *argtypes):
    """A numba intrinsic ``f(*args)`` calling the C function ``symbol`` with the numba types
    ``argtypes`` (:data:`PTR`: a numpy array's data pointer) and returning ``restype``."""

    def typer(*args):
        if len(args) != len(argtypes):
            raise TypeError(f"{symbol} takes {len(argtypes)} arguments, got {len(args)}")
        for i, (a, t) in enumerate(zip(args, argtypes, strict=True)):
            if t is PTR and not isinstance(a, types.Array):
                raise TypeError(f"{symbol}: argument {i} must be a numpy array (its data pointer), got {a}")
        actual = tuple(a if t is PTR else t for a, t in zip(args, argtypes, strict=True))
        return restype(*actual)

    def codegen(context, builder, signature, llargs):
        byte_ptr = ir.IntType(8).as_pointer()
        lltypes, values = [], []
        for t, st, v in zip(argtypes, signature.args, llargs, strict=True):
            if t is PTR:
                lltypes.append(byte_ptr)
                data = context.make_array(st)(context, builder, value=v).data
                values.append(builder.bitcast(data, byte_ptr))
            else:
                lltypes.append(context.get_value_type(t))
                values.append(v)
        fnty = ir.FunctionType(context.get_value_type(restype), lltypes)
        return builder.call(cgutils.get_or_insert_function(builder.module, fnty, symbol), values)

    names = ", ".join(f"a{i}" for i in range(len(argtypes)))
    namespace: dict = {}
    exec(f"def {symbol}(typingctx, {names}):\n    return typer({names}), codegen",
         {"typer": typer, "codegen": codegen}, namespace)
    return intrinsic(namespace[symbol])


#: the files the hw kernels compile in (any change discards every hw kernel's cache: a kernel freezes
#: the code and constants of what it calls); paths below dsa_mj/, as dsa_mj.kernels.cache names them
KERNEL_SOURCES = ("../hw/ccall.py", "../hw/realtime.py", "../hw/protocol.py", "../hw/auth.py",
                  "../hw/frames_kernel.py", "../hw/frames_target.py", "../hw/supervise.py",
                  "../hw/riglink.py", "../hw/rigloop.py", "../hw/target_kernel.py", "../hw/pingpong.py",
                  "kernels/slots.py", "control/kernel.py", "sim/linear_rig.py", "loop/signals.py",
                  "loop/rows.py")


def flush_stale(namespace: dict, stamp: str) -> None:
    """Discard the cached code of every numba dispatcher in ``namespace`` (a module's ``vars()``)
    when a file of :data:`KERNEL_SOURCES` changed (dsa_mj.kernels.cache.flush_if_stale)."""
    from numba.core.dispatcher import Dispatcher

    from dsa_mj.kernels.cache import flush_if_stale

    flush_if_stale([v for v in namespace.values() if isinstance(v, Dispatcher)], KERNEL_SOURCES, stamp)
