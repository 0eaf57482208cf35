"""Identification moves on any rig, through the Rig interface only: bounded, guarded, interruptible.

A :class:`Session` runs each move with the one loop (:func:`dsa_mj.loop.run_loop`) and a Python
controller object, so on a lab rig (``hw.safety.SupervisedRig`` around ``hw.driver.UdpRig``) the
same supervisor, arming and stop rules apply as for any experiment. The rig is seen through a
:class:`RigView` that exposes only what a lab rig has: ``reset``, ``step``, ``rehome``, ``close``,
``fs`` and the measurement (x_f, x_c, lock flags). No ground truth, no plant internals: the loop's
recorded ``x_f`` and ``x_c`` are then the two interferometers' readings.

Every move is bounded before it starts (duration, planned stroke inside :class:`Envelope`, the
session's total rig time) and guarded while it runs (x_c inside the travel, |x_f - x_c| and the
commands inside the envelope, the x_c head locked, a lab rig that really armed). A guard that
fires zeroes the outputs, disarms the rig and ends the move; so do the loop's own stops (lock loss,
end stop, force saturation, the supervisor's trips, Ctrl-C). Each move's measurements are kept in
``Session.records`` whatever ended it; a move that did not complete raises :class:`SequenceStopped`
with a one-line reason, and the caller keeps every measurement made so far.

Units: m, V, s, N.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsa_mj.loop import LoopLimits, StopReason, run_loop
from dsa_mj.params import RigParams
from dsa_mj.rig import Measurement, RigStopped
from dsa_mj.runtime.files import atomic_write
from dsa_mj.trajectory.moves import Trajectory

#: ticks after arming by which a lab rig must report that it armed
ARM_CHECK_TICK = 5


class SequenceStopped(RuntimeError):
    """An identification move did not complete; the message is the one-line reason."""


@dataclass(frozen=True)
class Envelope:
    """What identification may do on the rig (SI units). Defaults sit well inside the paper's rig
    (100 mm travel, +-1 mm fine stroke, 250 N, 0.40 m/s lock speed).

    travel_m: carriage positions the moves may plan to visit (x_c, evaluation interferometer);
    travel_margin_m: a measured x_c beyond travel by more than this stops the move;
    v_max_m_per_s: the largest carriage speed a move may plan;
    rel_max_m: |x_f - x_c| beyond this stops the move (the supervisor trips at 0.9 mm);
    u_f_max_V, F_c_max_N: the largest fine command and coarse force (K_ac u_c, prior K_ac);
    max_move_s, max_total_s: longest single move and total rig time of a session.
    """

    travel_m: tuple[float, float] = (0.0, 0.1)
    travel_margin_m: float = 2e-3
    v_max_m_per_s: float = 0.06
    rel_max_m: float = 0.5e-3
    u_f_max_V: float = 8.0
    F_c_max_N: float = 120.0
    max_move_s: float = 15.0
    max_total_s: float = 240.0

    def __post_init__(self) -> None:
        lo, hi = self.travel_m
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ValueError(f"Envelope.travel_m = {self.travel_m!r} must be (lo, hi) with hi > lo, m")
        for name in ("travel_margin_m", "v_max_m_per_s", "rel_max_m", "u_f_max_V", "F_c_max_N",
                     "max_move_s", "max_total_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Envelope.{name} = {v!r} must be a positive number")

    def check_trajectory(self, name: str, traj: Trajectory) -> None:
        """Refuse (ValueError) a carriage reference that leaves the travel or exceeds the speed cap."""
        lo, hi = self.travel_m
        for x in (traj.start_m, traj.end_m):
            if not lo <= x <= hi:
                raise ValueError(f"{name}: the move reaches x_c = {x * 1e3:.2f} mm, outside the travel "
                                 f"[{lo * 1e3:g}, {hi * 1e3:g}] mm")
        if traj.v_max_m_per_s > self.v_max_m_per_s:
            raise ValueError(f"{name}: planned speed {traj.v_max_m_per_s:.3g} m/s exceeds the identification "
                             f"cap {self.v_max_m_per_s:g} m/s")


class RigView:
    """A Rig seen through its interface only, with the identification guard (see module doc).

    Implements :class:`dsa_mj.rig.Rig`. ``x_c`` is the last measured carriage position (m): the
    identification controllers read it (the loop hands them x_f only). ``arm()`` arms a rig that
    has the notion (a lab rig); a simulated plant has none.
    """

    def __init__(self, rig, envelope: Envelope, K_ac_N_per_V: float):
        self._rig = rig
        self.fs = rig.fs
        self.tick = 0
        self.envelope = envelope
        lo, hi = envelope.travel_m
        self._x_lo, self._x_hi = lo - envelope.travel_margin_m, hi + envelope.travel_margin_m
        self._u_c_max = envelope.F_c_max_N / K_ac_N_per_V
        self._armed_at: int | None = None
        self.x_c = 0.0
        self.x_f = 0.0
        self.guard_message = ""

    # -- Rig interface -----------------------------------------------------------------------
    def reset(self, x_c0: float = 0.0) -> Measurement:
        self.guard_message = ""
        self._armed_at = None
        y = self._rig.reset(x_c0)
        self.tick, self.x_f, self.x_c = y.tick, y.x_f, y.x_c
        return y

    def arm(self) -> None:
        arm = getattr(self._rig, "arm", None)
        if arm is not None:
            arm()
            self._armed_at = self.tick

    def disarm_now(self) -> None:
        """Zero and disarm the rig at once (:class:`dsa_mj.rig.ArmableRig`: the loop calls it at the end
        of every move it armed)."""
        disarm_now = getattr(self._rig, "disarm_now", None)
        if disarm_now is not None:
            disarm_now()

    def step(self, u_f: float, u_c: float) -> Measurement:
        env = self.envelope
        if not (abs(u_f) <= env.u_f_max_V and abs(u_c) <= self._u_c_max):
            self._stop(f"command u_f = {u_f:.4g} V, u_c = {u_c:.4g} V beyond the identification envelope "
                       f"(|u_f| <= {env.u_f_max_V:g} V, |K_ac u_c| <= {env.F_c_max_N:g} N)")
        y = self._rig.step(u_f, u_c)
        self.tick, self.x_f, self.x_c = y.tick, y.x_f, y.x_c
        if not y.lock_c:
            self._stop(f"the x_c interferometer lost lock at tick {y.tick}")
        if not self._x_lo <= y.x_c <= self._x_hi:
            self._stop(f"x_c = {y.x_c * 1e3:.3f} mm left the travel [{self._x_lo * 1e3:g}, "
                       f"{self._x_hi * 1e3:g}] mm at tick {y.tick}")
        if abs(y.x_f - y.x_c) > env.rel_max_m:
            self._stop(f"|x_f - x_c| = {abs(y.x_f - y.x_c) * 1e3:.3f} mm beyond {env.rel_max_m * 1e3:g} mm "
                       f"at tick {y.tick}")
        if self._armed_at is not None and y.tick == self._armed_at + ARM_CHECK_TICK:
            if getattr(self._rig, "target_armed", True) is False:
                self._stop(f"the rig did not arm: {ARM_CHECK_TICK} ticks after ARM it still reports disarmed")
        return y

    def rehome(self) -> None:
        self._rig.rehome()

    def close(self) -> None:
        self._rig.close()

    # -- leaving the rig safe ----------------------------------------------------------------
    def park(self, reason: str = "identification move done") -> None:
        """Disarm a rig that has the notion and send one 0 V command (it goes out with the DISARM);
        best effort: a rig that is gone already is left to its own watchdog."""
        disarm = getattr(self._rig, "disarm", None)
        for _ in range(2):  # a second Ctrl-C while parking: try once more, then give up quietly
            try:
                if disarm is not None:
                    disarm(reason)
                self._rig.step(0.0, 0.0)
                return
            except (RigStopped, RuntimeError, OSError):
                return
            except KeyboardInterrupt:
                continue

    def _stop(self, message: str) -> None:
        self.guard_message = f"identification guard: {message}"
        self.park(self.guard_message)
        raise RigStopped(self.guard_message)


@dataclass
class MoveRecord:
    """One move's measurements, per tick n (arrays of length ``ticks``; SI units).

    x_f, x_c: the interferometers' readings y[n]; u_f, u_c: the commands u[n]; r: the loop's
    reference; injected: the signals the controller added (``e_f``, ``e_c`` at the plant inputs,
    ``d_f`` on the measured x_f), cut to ``ticks``. reason/message: how the move ended.
    """

    name: str
    fs: float
    x_c0: float
    reason: str
    message: str
    ticks: int
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    injected: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.reason == StopReason.COMPLETED.value

    def __getitem__(self, name: str) -> np.ndarray:
        return self.injected[name] if name in self.injected else self.signals[name]


class Session:
    """Runs identification moves on ``rig`` (a simulated Plant or a lab rig), keeping every record.

    prior: the RigParams the host assumes (limits, prior K_ac for the force cap); envelope: what the
    moves may do; arm: arm a lab rig after each reset (it moves only then); progress: callable(str);
    on_move: called with the session's rig time so far (s) after each move (a progress bar's count).
    """

    def __init__(self, rig, prior: RigParams, envelope: Envelope | None = None, *, arm: bool = False,
                 progress: Callable[[str], None] | None = None,
                 on_move: Callable[[float], None] | None = None):
        self.prior = prior
        self.envelope = envelope or Envelope()
        self.view = RigView(rig, self.envelope, prior.coarse.K_ac_N_per_V)
        self.fs = rig.fs
        self.arm = arm
        self.limits = LoopLimits.from_rig(prior)
        self.records: list[MoveRecord] = []
        self.rig_time_s = 0.0
        self._progress = progress
        self._on_move = on_move

    def progress(self, message: str) -> None:
        if self._progress is not None:
            self._progress(message)

    def move(self, name: str, controller, trajectory: Trajectory, duration_s: float,
             x_c0: float | None = None) -> MoveRecord:
        """One bounded move: ``controller`` (a dsa_mj.loop Controller with an ``injected`` dict of
        per-tick arrays) on ``trajectory`` (the carriage reference) for ``duration_s`` from rest at
        ``x_c0`` (default the trajectory's start). Returns its record; raises SequenceStopped (after
        keeping the record) if it did not complete, or before it starts if it would leave the envelope."""
        env = self.envelope
        x0 = trajectory.start_m if x_c0 is None else x_c0
        lo, hi = env.travel_m
        if not lo <= x0 <= hi:
            raise SequenceStopped(f"{name}: start x_c0 = {x0 * 1e3:.2f} mm is outside the travel")
        try:
            env.check_trajectory(name, trajectory)
        except ValueError as e:
            raise SequenceStopped(str(e)) from None
        if duration_s > env.max_move_s:
            raise SequenceStopped(f"{name}: {duration_s:g} s exceeds the longest move allowed "
                                  f"({env.max_move_s:g} s)")
        if self.rig_time_s + duration_s > env.max_total_s:
            raise SequenceStopped(f"{name}: the session's rig-time budget ({env.max_total_s:g} s) is used up")
        self.progress(f"{name}: {duration_s:.2f} s at x_c = {x0 * 1e3:.1f} mm")
        if hasattr(controller, "bind"):
            controller.bind(self.view)
        try:
            res = run_loop(self.view, controller, trajectory, duration_s, self.limits, x_c0=x0,
                           arm=self.arm, engine="python", progress=self.progress,
                           progress_every_s=max(1.0, duration_s / 4))
            reason, message, ticks, signals = res.reason.value, res.message, res.ticks, res.signals
        except KeyboardInterrupt:  # outside the loop's own handling (reset, arming)
            reason, message, ticks, signals = StopReason.INTERRUPTED.value, "interrupted", 0, {}
        except (RigStopped, RuntimeError, OSError, ValueError) as e:  # no answer, refused to arm, bad target
            reason, message, ticks, signals = "rig error", f"{type(e).__name__}: {e}", 0, {}
        finally:
            self.view.park()
        self.rig_time_s += ticks / self.fs
        if self._on_move is not None:
            self._on_move(self.rig_time_s)
        keep = ("x_f_meas", "x_c", "u_f", "u_c", "r")
        sig = {("x_f" if k == "x_f_meas" else k): np.asarray(signals[k]) for k in keep if k in signals}
        inj = {k: np.asarray(v[:ticks], dtype=float) for k, v in getattr(controller, "injected", {}).items()}
        rec = MoveRecord(name=name, fs=self.fs, x_c0=x0, reason=reason, message=message, ticks=ticks,
                         signals=sig, injected=inj)
        self.records.append(rec)
        if not rec.completed:
            raise SequenceStopped(f"{name}: {reason}" + (f": {message}" if message else ""))
        return rec

    def close(self) -> None:
        """Leave the rig at 0 V, disarmed, released."""
        self.view.park("identification finished")
        self.view.close()


def save_records(records: list[MoveRecord], path: str | Path) -> Path:
    """Every move's raw record in one ``.npz``: arrays ``<move index>/<signal>`` (m, V per tick: x_f,
    x_c, u_f, u_c, r and the injected signals), the moves' names in ``moves``, how each ended in
    ``reasons``. Returns the path."""
    arrays: dict[str, np.ndarray] = {"moves": np.array([r.name for r in records]),
                                     "reasons": np.array([f"{r.reason}: {r.message}" for r in records])}
    for i, r in enumerate(records):
        for k, v in {**r.signals, **r.injected}.items():
            arrays[f"{i}/{k}"] = v
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))
