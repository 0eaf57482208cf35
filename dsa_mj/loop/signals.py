"""What a run of the 20 kHz loop produces and what it talks to: signals, stop reasons, results, limits.

Per tick n the loop keeps the row :class:`Signal` (SI units), the recorder's default channels
(:data:`SIGNALS`, in this order), and the signals the controller declares of its own
(:class:`ControllerSignals`: ``recorded_signals`` of a Python controller, ``extra_signals`` of a
compiled one's kernel), in ``LoopResult.controller_signals``. A run ends with a :class:`StopReason`
and a message worded by :func:`stop_message`, the one writer both engines use. :class:`LoopJob` is
one run as the engines see it. The protocols say what the loop needs of the controller, the supervisor and the
recorder; the rig's side is in :mod:`dsa_mj.rig`.

No project imports: the recorder, the hardware path and the experiments import this without
loading the engines.
"""

from __future__ import annotations

import enum
import math
import numbers
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

#: How long (s) the coarse force may sit at its limit before a run stops (the loop) or trips (the
#: hardware supervisor): Tr1 needs ~60 N of 250 N, so a saturated motor means something is wrong.
COARSE_SATURATION_S = 0.05


class Signal(enum.IntEnum):
    """The row of tick n (the layout of the loop's output array, rows x ticks); members are numbered in
    declaration order and their names are the recorder's channel names."""

    def __new__(cls, doc: str):  # as dsa_mj.kernels.slots.Slots, without the import
        value = len(cls.__members__)
        member = int.__new__(cls, value)
        member._value_ = value
        member.doc = doc
        return member

    r = "reference r[n], m"
    r_c = "the controller's coarse reference r_c[n], m"
    x_f_meas = "y[n]: x_f as the control interferometer measured it, m"
    x_f = "true x_f at n Ts (simulated rigs; else the measured x_f), m"
    x_c = "true x_c at n Ts (simulated rigs; else the evaluation interferometer's), m"
    xhat_c = "the controller's Kalman estimate of x_c, m"
    e = "tracking error r - x_f_meas, m"
    rel = "fine stroke used x_f - x_c, m"
    u_f = "fine command u_f[n], V"
    u_c = "coarse command u_c[n], V"
    sigma = "the controller's sliding variable (19)"
    lock_f = "control interferometer locked (1) or not (0)"
    supervisor_ok = "the safety supervisor passed the command (1) or tripped (0)"


#: Signals kept for every tick (SI units): the recorder's default channels, in this order.
SIGNALS = tuple(s.name for s in Signal)


class StopReason(enum.StrEnum):
    COMPLETED = "completed"
    END_STOP = "fine actuator at its end stop"
    LOCK_LOSS = "interferometer lost lock"
    FORCE_SATURATION = "coarse force saturated too long"
    SUPERVISOR_TRIP = "safety supervisor tripped"
    NON_FINITE = "non-finite signal"
    INTERRUPTED = "interrupted"


def stop_message(reason: StopReason, tick: int, detail: str = "", *, F_max_N: float = math.nan,
                 held_s: float = math.nan) -> str:
    """The message of a run that stopped for ``reason`` at tick n = ``tick`` (both engines).

    detail: the controller's or the supervisor's own words, the whole message of NON_FINITE and
    SUPERVISOR_TRIP. F_max_N, held_s: the coarse force limit (N) and how long it was held (s),
    for FORCE_SATURATION. COMPLETED has no message.
    """
    if reason is StopReason.END_STOP:
        return f"fine actuator at its end stop at tick {tick}"
    if reason is StopReason.LOCK_LOSS:
        return f"control interferometer lost lock at tick {tick}"
    if reason is StopReason.FORCE_SATURATION:
        return f"|F_c| at {F_max_N:g} N for {held_s * 1e3:.1f} ms at tick {tick}"
    if reason is StopReason.INTERRUPTED:
        return f"interrupted at tick {tick}"
    return detail  # COMPLETED (""), NON_FINITE, SUPERVISOR_TRIP


@dataclass
class LoopResult:
    """Every tick of one run. ``signals[name]`` is an array of length ``ticks`` (SI units), for each
    name of :data:`SIGNALS`; ``controller_signals[name]`` the same for each signal the controller
    declared (:class:`ControllerSignals`, in its order), ``controller_units[name]`` its unit."""

    reason: StopReason
    message: str
    ticks: int
    fs: float
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    controller_signals: dict[str, np.ndarray] = field(default_factory=dict)
    controller_units: dict[str, str] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.reason is StopReason.COMPLETED

    @property
    def t(self) -> np.ndarray:
        """Tick times n / fs, s."""
        return np.arange(self.ticks) / self.fs

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def summary(self) -> dict[str, Any]:
        return {"reason": self.reason.value, "message": self.message, "ticks": self.ticks,
                "duration_s": self.ticks / self.fs}


@dataclass(frozen=True)
class LoopLimits:
    """When the loop stops on its own (besides the supervisor).

    saturation_s: the coarse force may sit at its limit this long (s) before the run stops.
    F_max_N: the coarse force limit, N; K_ac_N_per_V: to turn u_c into force.
    stroke_m: the fine stroke, for rigs without an end-stop flag (|x_f - x_c| measured).
    """

    F_max_N: float
    K_ac_N_per_V: float
    stroke_m: float
    saturation_s: float = COARSE_SATURATION_S

    def __post_init__(self) -> None:
        for name in ("F_max_N", "K_ac_N_per_V", "stroke_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LoopLimits.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.saturation_s >= 0:
            raise ValueError(f"LoopLimits.saturation_s must be >= 0 s, got {self.saturation_s!r}")

    @classmethod
    def from_rig(cls, params, saturation_s: float = COARSE_SATURATION_S) -> LoopLimits:
        """The limits of a dsa_mj.params.RigParams (its coarse force and fine stroke)."""
        return cls(F_max_N=params.coarse.F_max_N, K_ac_N_per_V=params.coarse.K_ac_N_per_V,
                   stroke_m=params.fine.stroke_m, saturation_s=saturation_s)


# ---- what the loop needs of the objects it is given --------------------------------------------
class Controller(Protocol):
    """A 20 kHz controller (dsa_mj.control.dsa): u[n] = step(y[n], r[n], r'[n], r''[n]).

    r_c, sigma, xhat_c: signals of the last step, recorded (m, -, m). ``step`` raises ValueError
    for a non-finite input or command; the loop then stops with NON_FINITE and its message.
    Optional: a class attribute ``recorded_signals = (("u_ilc", "V"), ...)`` names float attributes
    that hold more signals of the last step, recorded too (:class:`ControllerSignals`); a compiled
    controller (dsa_mj.control.kernel) declares them in its kernel's ``extra_signals`` instead.
    """

    r_c: float
    sigma: float
    xhat_c: float

    def reset(self, x_f0: float = 0.0) -> None: ...

    def step(self, x_f: float, r: float, r_d: float, r_dd: float) -> tuple[float, float]: ...


class Supervisor(Protocol):
    """A safety supervisor between controller and rig (hw.safety.Supervisor).

    ``filter(n, y, u_f, u_c)``: the command (V) that may be applied at tick n given y[n] (a
    dsa_mj.rig.Measurement); afterwards ``tripped`` tells whether it tripped, ``trip`` why.
    """

    tripped: bool
    trip: object

    def filter(self, tick: int, meas: Any, u_f: float, u_c: float) -> tuple[float, float]: ...


class TickRecorder(Protocol):
    """A recorder of tick rows: ``append(n, row)``, row in the order of :data:`SIGNALS`."""

    def append(self, tick: int, row: tuple) -> None: ...


@runtime_checkable
class BlockRecorder(Protocol):
    """A run recorder that takes whole blocks of ticks and stop events (dsa_mj.record's run).

    channels: what a row holds; the loop hands it its own blocks when they are :data:`SIGNALS`
    (else a row per tick through ``append``). ``append_block(n0, values)``: ticks n0 ... n0 + N - 1,
    values (N, len(channels)). ``log_event(n, text, level)``: why the run stopped.
    """

    channels: tuple[str, ...]

    def append(self, tick: int, row: tuple) -> None: ...

    def append_block(self, tick0: int, values: np.ndarray) -> None: ...

    def log_event(self, tick: int, text: str, level: str = "WARN") -> None: ...


@runtime_checkable
class ProgressBar(Protocol):
    """A progress report the loop moves to the simulated time done, s (dsa_mj.runtime.progress.Progress: a
    bar with ETA on a terminal, the loop's plain lines on a pipe)."""

    def update_to(self, done: float) -> None: ...


@dataclass(frozen=True)
class ControllerSignals:
    """The signals a controller records beyond :data:`SIGNALS`: names, units, and how the Python
    engine reads them after each step (``read() -> tuple`` of floats; None when there are none).

    Declared by a Python controller as ``recorded_signals = ((name, unit), ...)`` (float attributes
    read after each step), by a compiled one as its kernel's ``extra_signals`` (state slots read
    after each step, by both engines: the same floats). Names are identifiers, unique, and none
    of :data:`SIGNALS`; units are strings (SI: "m", "V", "m/s", "" for none).
    """

    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    read: Callable[[], tuple] | None = None

    @classmethod
    def check(cls, pairs: object, owner: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(names, units) of ``pairs`` = ((name, unit), ...) declared by ``owner`` (for the
        message), or a one-line ValueError saying what is wrong."""
        try:
            items = [tuple(p) for p in pairs]
        except TypeError:
            items = None
        if items is None or not all(len(p) == 2 for p in items):
            raise ValueError(f"{owner}: the recorded signals must be ((name, unit), ...), got {pairs!r}")
        names, units = tuple(p[0] for p in items), tuple(p[1] for p in items)
        for name, unit in items:
            if not (isinstance(name, str) and name.isidentifier() and isinstance(unit, str)):
                raise ValueError(f"{owner}: recorded signal {(name, unit)!r} is not (identifier, unit)")
            if name in SIGNALS:
                raise ValueError(f"{owner}: recorded signal {name!r} is one of the loop's own SIGNALS")
        if len(set(names)) != len(names):
            raise ValueError(f"{owner}: recorded signals repeat a name: {list(names)}")
        return names, units

    @classmethod
    def of(cls, controller: object, kernel: Any = None) -> ControllerSignals:
        """What ``controller`` declares: the ``extra_signals`` of ``kernel``, its compiled kernel
        (dsa_mj.control.kernel.kernel_of) if it has one, else its ``recorded_signals`` (none: no
        signals). Declaring both is refused (ValueError): the kernel's are what the compiled loops
        record."""
        owner = type(controller).__name__
        declared = getattr(controller, "recorded_signals", ())
        if kernel is None:
            names, units = cls.check(declared, f"{owner}.recorded_signals")
            if not names:
                return cls()
            get = operator.attrgetter(*names)
            read = (lambda: (get(controller),)) if len(names) == 1 else (lambda: get(controller))
            return cls(names, units, read)
        if declared:
            raise ValueError(f"{owner} declares recorded_signals and has a compiled kernel: declare its "
                             "signals once, in the kernel's extra_signals")
        names, units = cls.check([e[:2] for e in kernel.extra_signals], f"{owner}.controller_kernel()")
        if not names:
            return cls()
        slots, item = tuple(int(e[2]) for e in kernel.extra_signals), kernel.state.item
        return cls(names, units, lambda: tuple(map(item, slots)))

    def check_readable(self, owner: str) -> None:
        """Read the signals once (after the controller's reset): a one-line ValueError for a name
        that is not a real-number attribute."""
        if self.read is None:
            return
        try:
            values = self.read()
        except AttributeError as e:
            raise ValueError(f"{owner}.recorded_signals: {e}") from None
        for name, v in zip(self.names, values, strict=True):
            if not isinstance(v, numbers.Real):
                raise ValueError(f"{owner}.recorded_signals: {name} is {type(v).__name__}, not a float")


# ---- one run as the engines see it ---------------------------------------------------------------
@dataclass
class LoopJob:
    """One run, set up by ``run_loop`` for either engine.

    refs: r, r', r'' per tick (m, m/s, m/s^2; contiguous float arrays). out: (len(SIGNALS), ticks),
    NaN until a tick is written. progress: callable(str) for a line every ``progress_every`` ticks,
    a :class:`ProgressBar` moved to the simulated time then, or None. chunk: ticks per block moved
    into ``out`` / handed to ``block_recorder``. controller_signals: what the controller records of
    its own; controller_out: (len(controller_signals.names), ticks), NaN until a tick is written.
    feedforward: (2, ticks) V added to the controller's u_f (row 0) and u_c (row 1) at every tick
    (dsa_mj/loop/feedforward.py; zeros: none); ``has_feedforward`` says whether any is non-zero.
    """

    fs: float
    duration_s: float
    refs: tuple[np.ndarray, np.ndarray, np.ndarray]
    out: np.ndarray
    limits: LoopLimits
    progress: Callable[[str], None] | ProgressBar | None
    progress_every: int
    chunk: int
    block_recorder: BlockRecorder | None
    controller_signals: ControllerSignals = field(default_factory=ControllerSignals)
    controller_out: np.ndarray | None = None
    feedforward: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.controller_out is None:
            self.controller_out = np.full((len(self.controller_signals.names), self.n_ticks), np.nan)
        if self.feedforward is None:
            self.feedforward = np.zeros((2, self.n_ticks))
        if self.feedforward.shape != (2, self.n_ticks) or not self.feedforward.flags.c_contiguous:
            raise ValueError(f"the feedforward must be a contiguous (2, {self.n_ticks}) array, "
                             f"got {self.feedforward.shape}")

    @property
    def has_feedforward(self) -> bool:
        return bool(np.any(self.feedforward))

    @property
    def n_ticks(self) -> int:
        return self.out.shape[1]

    @property
    def sat_limit_V(self) -> float:
        """|u_c| at which the coarse force is at its limit, V (F_c = K_ac u_c, (1))."""
        return self.limits.F_max_N / self.limits.K_ac_N_per_V

    @property
    def sat_ticks_max(self) -> int:
        """Ticks the coarse force may sit at its limit; one more stops the run."""
        return round(self.limits.saturation_s * self.fs)

    def progress_line(self, ticks_done: int) -> str:
        return f"t = {ticks_done / self.fs:.2f} / {self.duration_s:.2f} s"

    def report_progress(self, ticks_done: int) -> None:
        """After ``ticks_done`` ticks: the line "t = 0.50 / 2.50 s" to a callable, or the simulated
        time done (s) to a :class:`ProgressBar`."""
        if isinstance(self.progress, ProgressBar):
            self.progress.update_to(ticks_done / self.fs)
        else:
            self.progress(self.progress_line(ticks_done))

    def stop(self, reason: StopReason, tick: int, detail: str = "") -> tuple[StopReason, str]:
        """(reason, :func:`stop_message`) for a stop at tick n (a saturation held the allowed
        ticks plus one)."""
        held_s = (self.sat_ticks_max + 1) / self.fs
        return reason, stop_message(reason, tick, detail, F_max_N=self.limits.F_max_N, held_s=held_s)
