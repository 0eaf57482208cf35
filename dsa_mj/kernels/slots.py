"""Named slot layouts of the numba kernels' arrays: one declaration per array, one line per slot.

A layout is an :class:`Slots` subclass whose members are the slot names, each given its one-line
doc; members are numbered 0, 1, ... in declaration order and are ints (an ``IntEnum``)::

    class PlantState(Slots):
        X_C = "true x_c at the last sample, m"
        X_F = "true x_f at the last sample, m"

    st = np.zeros(len(PlantState))
    st[PlantState.X_F] = 1e-3
    print(PlantState.describe(st))  # X_C = 0.0 ... one slot a line

numba types an IntEnum member as a compile-time constant: ``st[PlantState.X_F]`` in a jitted
kernel compiles to the same machine code as ``st[1]`` (checked with numba 0.68), and its cache
stores the folded values. In interpreted per-tick code an IntEnum member look-up costs ~0.1 us on
Python 3.11 (the enum metaclass's ``__getattr__`` hook): code that reads a slot every tick binds
``int(Layout.SLOT)`` once instead.

No project imports: the plant, the controllers and the loop all build on it.
"""

from __future__ import annotations

import enum

import numpy as np


class Slots(enum.IntEnum):
    """Base of a layout: members are ``NAME = "one-line doc"``, numbered in declaration order."""

    def __new__(cls, doc: str):
        value = len(cls.__members__)
        member = int.__new__(cls, value)
        member._value_ = value
        member.doc = doc
        return member

    @classmethod
    def describe(cls, values) -> str:
        """Each slot of ``values`` (an array in this layout), one a line: ``NAME = value  # doc``.

        For debugging a kernel array: ``print(CtrlCoef.describe(controller.coef))``. A 2-D array
        is read as one row per slot (its first values are shown).
        """
        a = np.asarray(values)
        if a.ndim not in (1, 2) or a.shape[0] != len(cls):
            raise ValueError(f"{cls.__name__} has {len(cls)} slots; got an array of shape {a.shape}")
        width = max(len(m.name) for m in cls)
        lines = []
        for m in cls:
            v = a[m]
            text = repr(v.item()) if a.ndim == 1 else np.array2string(v, threshold=6, edgeitems=3)
            lines.append(f"{m.name:<{width}} = {text}  # {m.doc}")
        return "\n".join(lines)
