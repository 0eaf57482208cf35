"""Fault injection on its own (hw/faults.py): which ticks a fault covers, what leaves on the wire."""

from __future__ import annotations

import pytest

from hw.faults import NO_FAULTS, Fault, FaultInjector, FaultKind, TickFaults

FRAME = bytes(range(40))
PREV = bytes(40)


def test_a_fault_covers_its_ticks_and_the_persistent_ones_last():
    assert [n for n in range(10) if Fault(FaultKind.DROP, 3, 2).active(n)] == [3, 4]
    assert [n for n in range(10) if Fault(FaultKind.DROP, 3, 0).active(n)] == list(range(3, 10))
    for kind in (FaultKind.LOCK_LOSS, FaultKind.SILENT):  # ticks is ignored: until REHOME / RESET
        assert [n for n in range(10) if Fault(kind, 3, 1).active(n)] == list(range(3, 10))
    assert Fault("late", 1).kind is FaultKind.LATE
    with pytest.raises(ValueError, match="tick >= 1"):
        Fault(FaultKind.DROP, 0)
    with pytest.raises(ValueError, match=">= 0"):
        Fault(FaultKind.DROP, 1, -1)
    with pytest.raises(TypeError, match="Fault objects"):
        FaultInjector([("drop", 1)])


def test_target_state_per_tick():
    inj = FaultInjector([Fault(FaultKind.LATE, 2, 2), Fault(FaultKind.AMP_FAULT, 3),
                         Fault(FaultKind.STUCK_SENSOR, 4), Fault(FaultKind.LOCK_LOSS, 5),
                         Fault(FaultKind.SILENT, 6)])
    assert inj.at(1) == NO_FAULTS
    assert inj.at(2) == TickFaults(late=True)
    assert inj.at(3) == TickFaults(late=True, amp_fault=True)
    assert inj.at(4) == TickFaults(stuck_sensor=True)
    assert inj.at(5) == TickFaults(lock_loss=True)  # the onset only: the emulator keeps the state
    assert inj.at(6) == TickFaults(silent=True)
    assert inj.at(7) == NO_FAULTS
    assert FaultInjector().at(5) is NO_FAULTS


def test_what_leaves_on_the_wire():
    inj = FaultInjector([Fault(FaultKind.DROP, 2), Fault(FaultKind.DUPLICATE, 3), Fault(FaultKind.REORDER, 4),
                         Fault(FaultKind.CORRUPT, 5)])
    assert inj.wire(1, PREV) == [PREV]
    assert inj.wire(2, FRAME) == []  # dropped, yet it is the frame a reorder delivers next
    assert inj.wire(3, PREV) == [PREV, PREV]
    inj.wire(3, FRAME)
    assert inj.wire(4, PREV) == [PREV, FRAME]
    [bad] = inj.wire(5, FRAME)
    flipped = [(a ^ b) for a, b in zip(bad, FRAME, strict=True) if a != b]
    assert len(flipped) == 1 and bin(flipped[0]).count("1") == 1  # exactly one bit
    inj.new_session()  # a RESET: nothing earlier to reorder
    assert inj.wire(4, FRAME) == [FRAME]


def test_the_corrupted_bit_follows_the_seed():
    def bits(seed):
        inj = FaultInjector([Fault(FaultKind.CORRUPT, 1, 0)], seed)
        return [bytes(inj.wire(n, FRAME)[0]) for n in range(1, 20)]

    assert bits(1) == bits(1)
    assert bits(1) != bits(2)
