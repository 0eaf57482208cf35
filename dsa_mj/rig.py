"""The rig interface shared by the MuJoCo plant and the lab-rig driver, and its timing contract.

Timing contract
---------------
The same for every rig, loop, controller and recording; written here only, and referred to
elsewhere as "the timing contract, dsa_mj/rig.py" (hw/PROTOCOL.md puts it on the wire):

* time is the integer tick n, never an accumulated float: t = n Ts, with Ts = 1/fs and
  fs = 20 kHz (``RigParams.fs_hz``, models/dsa.xml);
* the measurement y[n] is sampled at t = n Ts (``reset`` returns y[0], ``step`` returns y[n+1]);
* the command u[n] = (u_f, u_c) is computed from y[n] (and the reference at t = n Ts) and
  applied by ``step(u_f, u_c)`` at n Ts + d, held until the next command is applied (zero-order
  hold): over [n Ts + d, (n+1) Ts + d). So over the tick [n Ts, (n+1) Ts) the DACs output
  u[n-1] for the first d and u[n] for the rest;
* the command delay d is fixed and known: ``RigParams.delay_s`` = ``delay_ticks`` Ts, in
  [0, Ts), a whole number of physics steps (models/dsa.xml ``command_delay_ticks`` = 0.5: d =
  Ts/2 = 25 us). It is the time a rig has to compute u[n] and bring it to the DACs: a lab target
  applies u[n] exactly d after sampling y[n] and counts a later command as a miss (hw/PROTOCOL.md,
  the INFO deadline is d); the simulated rig applies it d into the tick (dsa_mj/sim/plant.py);
  the design models the delayed hold exactly (the Kalman filter and the loops' margins,
  docs/design.md §11). delay_ticks = 0 is the idealised rig with u[n] applied at n Ts;
* what a rig reports about a tick is its state at the tick's end: ``Truth.u_f, u_c`` after
  ``step`` are u[n] as the DACs output it (quantised, limited), applied from n Ts + d.

:class:`Rig` is what every rig implements. What some rigs offer beyond it is a protocol of its
own, which the loop and the supervisor check once (``isinstance``), never by probing attributes:
:class:`EndStopRig` (a flag for the fine end stop), :class:`SimulatedRig` (also the ground truth),
:class:`ArmableRig` (nothing moves unless armed), :class:`ParametrisedRig` (its RigParams),
:class:`CompiledLoopRig` (it runs a whole run of the loop in compiled code itself).

Units: metres, volts, seconds, newtons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from dsa_mj.params import RigParams


@dataclass(slots=True)
class Measurement:
    """What the rig's sensors report at tick n (Sec. 2).

    x_f: control interferometer, fine position measured from the frame, m (1.25 nm steps).
    x_c: evaluation interferometer on the carriage, m. Never used by a controller.
    lock_f, lock_c: interferometer lock; once lost it stays lost until ``rehome``.
    The object is reused by a rig from tick to tick: copy what you keep.
    """

    tick: int = 0
    x_f: float = 0.0
    x_c: float = 0.0
    lock_f: bool = True
    lock_c: bool = True


@dataclass(slots=True)
class Truth:
    """Ground truth of the simulated rig at tick n, for evaluation only (SI units).

    x_f, x_c: fine and coarse positions measured from the frame (what ideal heads would read), m.
    v_f, v_c: their velocities, m/s.  F_f: coil force after the electrical lag, N.
    F_c: motor force after the force limit, N.  d_c: bearing friction force on the carriage, N.
    x_frame: frame displacement w.r.t. the floor datum, m.  x_floor: floor displacement, m.
    u_f, u_c: the DAC outputs now, V: the last command as applied (quantised, limited), held since
    d into the last tick (the timing contract above).
    """

    tick: int = 0
    x_f: float = 0.0
    x_c: float = 0.0
    v_f: float = 0.0
    v_c: float = 0.0
    F_f: float = 0.0
    F_c: float = 0.0
    d_c: float = 0.0
    x_frame: float = 0.0
    x_floor: float = 0.0
    u_f: float = 0.0
    u_c: float = 0.0


class RigStopped(RuntimeError):
    """The rig refused to go on (e.g. its safety supervisor tripped); the message says why.

    The 20 kHz loop ends the run cleanly on it, with every tick up to the stop kept.
    """


class Rig(Protocol):
    """A 20 kHz rig: the MuJoCo plant (:mod:`dsa_mj.sim.plant`) or the lab-rig driver (:mod:`hw`)."""

    fs: float  #: sampling frequency, Hz
    tick: int  #: current tick n

    def reset(self, x_c0: float = 0.0) -> Measurement:
        """Put the rig at rest with the carriage at x_c0 (m); tick = 0; return y[0]."""
        ...

    def step(self, u_f: float, u_c: float) -> Measurement:
        """Apply u[n] = (u_f, u_c) in volts at n Ts + d (the timing contract); return y[n+1]."""
        ...

    def rehome(self) -> None:
        """Re-establish interferometer lock (counts restart from the current true position)."""
        ...

    def close(self) -> None:
        """Release the rig (zero outputs)."""
        ...


@runtime_checkable
class EndStopRig(Rig, Protocol):
    """A rig that knows when the lens touches its +-stroke end stop (Sec. 2): the loop stops on
    this flag (after a step), else on the measured |x_f - x_c| >= stroke."""

    @property
    def fine_at_end_stop(self) -> bool:
        """The lens is at its end stop now (after the last step)."""
        ...


@runtime_checkable
class SimulatedRig(EndStopRig, Protocol):
    """A simulated rig (:class:`dsa_mj.sim.plant.Plant`): its ground truth, which the loop records as
    x_f, x_c (a lab rig records what its interferometers measured)."""

    stroke_touch_m: float  #: |fine deflection| at which the lens touches the end stop, m

    def true_positions(self) -> tuple[float, float]:
        """(x_f, x_c) true at the current tick, m."""
        ...


@runtime_checkable
class ArmableRig(Protocol):
    """A rig on which nothing moves unless armed (hw.safety.SupervisedRig, hw.driver.UdpRig)."""

    def arm(self) -> None:
        """Let commands through from the next step on."""
        ...

    def disarm_now(self) -> None:
        """Zero the outputs and disarm at once, outside the tick sequence (no further step is
        needed). Best effort: a rig whose link is gone relies on its target's watchdog. The loop
        calls it on every way out of a run it armed (completed, stopped, error, interrupt)."""
        ...


@runtime_checkable
class ParametrisedRig(Protocol):
    """A rig that carries the RigParams it is built to (the plant, the UDP driver, the emulator's
    LinearRig): limits and resolutions derive from it."""

    params: RigParams


@runtime_checkable
class CompiledLoopRig(Protocol):
    """A rig that runs a whole run of the 20 kHz loop itself, in compiled code, with a compiled
    controller (hw.safety.SupervisedRig around hw.driver.UdpRig: hw/rigloop.py). ``run_loop``
    hands it the run (engine "auto" / "compiled") when the controller has a kernel
    (dsa_mj.control.kernel.CompiledController) and no per-tick recorder or outside supervisor
    is given; the rows it writes are the Python engine's (dsa_mj.loop.signals.SIGNALS)."""

    #: what the OS granted the last compiled run (hw.realtime.Scheduling), None before one
    scheduling: object | None
    #: the last compiled run's timing against the rig (misses, catch-ups: result.json), None before one
    timing: dict[str, int] | None

    def compiled_loop_refusal(self, kernel) -> str | None:
        """Why this rig cannot run the loop compiled with the controller ``kernel`` (a
        dsa_mj.control.kernel.ControllerKernel) now (one clause), or None; compiles and warms what
        it needs (called before ``reset``: nothing is armed yet)."""
        ...

    def run_compiled(self, job, kernel) -> tuple:
        """Run ``job`` (a dsa_mj.loop.signals.LoopJob; after reset, arm and the controller's reset)
        with the controller ``kernel`` (a dsa_mj.control.kernel.ControllerKernel); returns
        (reason, message, ticks) as dsa_mj.loop.python.run does, every tick up to the stop in
        ``job.out``, and the rig disarmed at 0 V on every way out."""
        ...
