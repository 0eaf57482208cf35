"""The named slot layouts of the kernel arrays (dsa_mj/kernels/slots.py): one declaration each, sizes that
match the arrays, a doc per slot, and ``describe`` printing an array slot by slot."""

from __future__ import annotations

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.control.fused import CtrlCoef, CtrlState, CtrlStatus
from dsa_mj.design import make_design
from dsa_mj.loop import SIGNALS, Signal
from dsa_mj.loop.compiled import LoopState, SegmentEnd
from dsa_mj.params import RigParams
from dsa_mj.record import CHANNELS
from dsa_mj.sim.plant import SLIDES, Plant, PlantBlockRow, PlantDof, PlantIntParam, PlantParam, PlantState

LAYOUTS = (PlantDof, PlantIntParam, PlantParam, PlantState, PlantBlockRow, CtrlCoef, CtrlState, CtrlStatus,
           SegmentEnd, LoopState, Signal)


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda c: c.__name__)
def test_a_layout_numbers_its_slots_in_order_each_with_a_doc(layout):
    assert [int(m) for m in layout] == list(range(len(layout)))
    assert all(isinstance(m.doc, str) and m.doc.strip() for m in layout)


def test_the_arrays_have_their_layouts_sizes():
    plant = Plant(RigParams.default(), seed=0)
    ip, fp, st, blk, *_ = plant.kernel_arrays()
    assert (ip.shape, fp.shape, st.shape, blk.shape[0]) == (
        (len(PlantIntParam),), (len(PlantParam),), (len(PlantState),), len(PlantBlockRow))
    assert plant.model.nq == len(PlantDof) and SLIDES[PlantDof.BEARING_SLIP] == "bearing_slip"
    coef, state = DSAController(make_design()).kernel_arrays()
    assert coef.shape == (len(CtrlCoef),) and state.shape == (len(CtrlState),)
    assert SIGNALS == CHANNELS == tuple(m.name for m in Signal)


def test_describe_prints_every_slot_name_and_value():
    ctrl = DSAController(make_design())
    ctrl.reset(1e-3)
    text = CtrlState.describe(ctrl.state)
    lines = text.splitlines()
    assert len(lines) == len(CtrlState)
    for line, slot in zip(lines, CtrlState, strict=True):
        name, rest = line.split(" = ", 1)
        value, doc = rest.split("  # ", 1)
        assert name.strip() == slot.name and doc == slot.doc
        assert float(value) == ctrl.state[slot]  # repr of the float: exact
    assert "KF_XC" in text and f"= {1e-3!r}" in text.split("KF_XC", 1)[1].splitlines()[0]


def test_describe_of_row_arrays_and_wrong_sizes():
    blk = np.arange(len(PlantBlockRow) * 10, dtype=float).reshape(len(PlantBlockRow), 10)
    lines = PlantBlockRow.describe(blk).splitlines()
    assert lines[0].startswith("FLOOR_X") and "[0. 1. 2." in lines[0]
    with pytest.raises(ValueError, match=f"CtrlCoef has {len(CtrlCoef)} slots"):
        CtrlCoef.describe(np.zeros(3))
