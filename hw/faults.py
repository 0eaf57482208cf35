"""Fault injection for the rig emulator: what goes wrong at the target or on the link, and when.

A :class:`Fault` is a kind (:class:`FaultKind`) over a range of ticks of every session.
:class:`FaultInjector` answers, tick by tick, what the faults do: the target's state
(:meth:`FaultInjector.at`: a late frame, an amplifier fault, a frozen count, lock lost, the link
gone silent) and the datagrams that leave for the sensor frame y[n]
(:meth:`FaultInjector.wire`: dropped, corrupted, duplicated, reordered). The emulator
(:mod:`hw.emulator`) applies both; this module knows nothing of sockets or of the rig.
"""

from __future__ import annotations

import enum
import random
from collections.abc import Iterable
from dataclasses import dataclass


class FaultKind(enum.Enum):
    """What goes wrong at the target or on the link."""

    DROP = "drop"  #: y[n] is not sent
    LATE = "late"  #: y[n] leaves so late that its answer misses the deadline
    DUPLICATE = "duplicate"  #: y[n] is sent twice
    REORDER = "reorder"  #: y[n-1] is delivered again after y[n]
    CORRUPT = "corrupt"  #: one bit of y[n] is flipped on the wire
    LOCK_LOSS = "lock_loss"  #: the x_f interferometer loses lock at n (until REHOME)
    STUCK_SENSOR = "stuck_sensor"  #: the x_f count freezes (lock still reported)
    SILENT = "silent"  #: the link goes silent both ways at n (until the next RESET)
    AMP_FAULT = "amp_fault"  #: the amplifier faults: outputs forced to 0 V, ARM refused


#: kinds that start at ``tick`` and persist (until REHOME / RESET)
PERSISTENT = (FaultKind.LOCK_LOSS, FaultKind.SILENT)


@dataclass(frozen=True)
class Fault:
    """``kind`` over the ticks [tick, tick + ticks) of every session (ticks = 0: to its end).
    LOCK_LOSS and SILENT start at ``tick`` and persist (until REHOME / RESET)."""

    kind: FaultKind
    tick: int
    ticks: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.kind, FaultKind):
            object.__setattr__(self, "kind", FaultKind(self.kind))
        if self.tick < 1:
            raise ValueError(f"Fault.tick = {self.tick}: faults start at tick >= 1 (tick 0 answers RESET)")
        if self.ticks < 0:
            raise ValueError(f"Fault.ticks = {self.ticks} must be >= 0 (0: to the end of the session)")

    def active(self, n: int) -> bool:
        """True at tick n."""
        if self.kind in PERSISTENT or self.ticks == 0:
            return n >= self.tick
        return self.tick <= n < self.tick + self.ticks


@dataclass(frozen=True)
class TickFaults:
    """What the faults do to the target at one tick."""

    late: bool = False  #: y[n] leaves at the deadline
    amp_fault: bool = False  #: the amplifier is faulted
    stuck_sensor: bool = False  #: the x_f count is frozen
    lock_loss: bool = False  #: the x_f interferometer loses lock at this tick
    silent: bool = False  #: the link goes silent at this tick


NO_FAULTS = TickFaults()


class FaultInjector:
    """The faults of an emulator, applied tick by tick (the same in every session).

    seed: the random stream that picks the bit a CORRUPT fault flips (one stream for the
    emulator's lifetime).
    """

    def __init__(self, faults: Iterable[Fault] = (), seed: int = 0):
        self.faults = tuple(faults)
        for f in self.faults:
            if not isinstance(f, Fault):
                raise TypeError(f"faults must be Fault objects, got {f!r}")
        self._rng = random.Random(seed)
        self._prev: bytes | None = None

    def new_session(self) -> None:
        """A RESET: no earlier sensor frame to deliver out of order."""
        self._prev = None

    def at(self, n: int) -> TickFaults:
        """The target's fault state at tick n."""
        if not self.faults:
            return NO_FAULTS
        late = amp = stuck = lock_loss = silent = False
        for f in self.faults:
            if not f.active(n):
                continue
            k = f.kind
            if k is FaultKind.LOCK_LOSS and n == f.tick:
                lock_loss = True
            elif k is FaultKind.SILENT and n == f.tick:
                silent = True
            elif k is FaultKind.AMP_FAULT:
                amp = True
            elif k is FaultKind.STUCK_SENSOR:
                stuck = True
            elif k is FaultKind.LATE:
                late = True
        return TickFaults(late, amp, stuck, lock_loss, silent)

    def wire(self, n: int, frame: bytes | bytearray | memoryview) -> list[bytes | bytearray | memoryview]:
        """The datagrams that leave for the sensor frame y[n] ``frame``, in order; [] if it is dropped.

        CORRUPT flips one bit of y[n]; DUPLICATE sends y[n] (intact) again; REORDER sends y[n-1]
        after it (the frame of the previous tick, sent or dropped).
        """
        if not self.faults:
            return [frame]
        kinds = {f.kind for f in self.faults if f.active(n)}
        prev, self._prev = self._prev, bytes(frame)
        if FaultKind.DROP in kinds:
            return []
        out: list[bytes | bytearray | memoryview] = []
        if FaultKind.CORRUPT in kinds:
            bad = bytearray(frame)
            bad[self._rng.randrange(len(bad))] ^= 1 << self._rng.randrange(8)
            out.append(bad)
        else:
            out.append(frame)
        if FaultKind.DUPLICATE in kinds:
            out.append(frame)
        if FaultKind.REORDER in kinds and prev is not None:
            out.append(prev)
        return out
