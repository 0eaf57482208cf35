"""The identification experiments on a lab rig (``--rig HOST:PORT --arm``), through its interface only.

frequency_response, floor_disturbance, friction and fine_loop run on the simulated rig as they
always did (their simulated path is unchanged, bit for bit) and, with ``--rig``, through the rig
interface alone: the phase-1 identification moves of :mod:`dsa_mj.identification` (commands in;
x_f, the evaluation interferometer's x_c and the status out; no ground truth, no plant internals),
each bounded and guarded by a :class:`~dsa_mj.identification.session.Session` on the supervised
rig. What they take as known (m_f, m_c, K_ac for the loops that drive the moves, the coil lag) is
the model the controllers are designed from, ``ctx.design_params`` (``--config``, or
``--design-config``), as on the simulated rig.

    with identification_session(ctx) as session:
        fine = identify_fine(session, plan)

Identification moves the rig, so without ``--arm`` it is refused before anything is sent (one line;
``dsa-mj run`` exits 2). The moves' raw records are written to ``RUN/records.npz`` however the run
ends; a move the rig stops (a trip, a limit, no answer, no arming) ends the run as a stopped run
(experiments/run.py: kept as ``OUT/NAME.stopped``, its line naming the move and the reason, exit
1), or, if nothing was measured yet, as a refusal in one line (exit 2); Ctrl-C ends it as an
interrupt. Checks that need the simulation's ground
truth are kept in result.json, not evaluated (``pass`` null, :data:`NOT_EVALUATED` in the note).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dsa_mj.identification.session import Envelope, MoveRecord, Session
    from experiments.common import Check, RunContext

#: the note of a check that needs what only the simulation knows
NOT_EVALUATED = "not evaluated on a lab rig: it needs the simulation's ground truth"
#: the raw records of a run on a rig, in its folder
RECORDS_FILE = "records.npz"


def on_rig(ctx: RunContext) -> bool:
    """Does this run drive a lab rig (``--rig``)?"""
    return bool(ctx.options.rig)


def not_evaluated(check: Check, why: str = NOT_EVALUATED) -> Check:
    """``check`` kept for the record but not evaluated (``passed`` None, ``why`` in its note)."""
    check.passed = None
    check.note = why
    return check


def rig_note(ctx: RunContext, measured: str) -> str:
    """The note that says where and how a run on a rig measured: ``measured`` is what it did."""
    return (f"measured on the lab rig at {ctx.options.rig} through its interface only (commands, x_f, "
            f"x_c, status), supervised and armed: {measured}. Known: the model the controllers are "
            f"designed from ({ctx.design}).")


@contextmanager
def identification_session(ctx: RunContext, envelope: Envelope | None = None) -> Iterator[Session]:
    """A Session on ``ctx``'s lab rig (supervised, armed for each move) with ``ctx.design_params``
    as the prior; closed (0 V, disarmed) and its records saved to RUN/records.npz on leaving.

    Refuses (SystemExit, one line) without ``--arm``. A move that does not complete ends the run:
    :class:`experiments.common.RunStopped` naming the move and the reason (SystemExit if no move
    measured anything), or KeyboardInterrupt if it was interrupted."""
    from dsa_mj.identification.session import SequenceStopped, Session, save_records
    from dsa_mj.loop import StopReason
    from experiments.common import RunStopped

    ctx.options.require_arm(ctx.name, "identifying a lab rig moves it")
    session = Session(ctx.make_rig(), ctx.design_params, envelope, arm=True, progress=ctx.progress)
    try:
        yield session
    except SequenceStopped as e:
        last = session.records[-1] if session.records else None
        if last is not None and last.reason == StopReason.INTERRUPTED.value:
            raise KeyboardInterrupt(str(e)) from None
        if not any(r.ticks for r in session.records):  # nothing measured: e.g. a rig nobody serves
            raise SystemExit(f"{ctx.name}: stopped on the rig: {e}") from None
        move = last.name if last is not None else ctx.name
        ctx.run_status[move] = last.reason if last is not None else "stopped"
        ctx.stop_messages[move] = str(e)
        raise RunStopped(move, str(e)) from None  # a stopped run: kept, not evaluated (experiments/run.py)
    finally:
        session.close()
        save_records(session.records, ctx.folder / RECORDS_FILE)


def find_record(session: Session, name: str) -> MoveRecord:
    """The last record of the move called ``name`` (its first words suffice)."""
    for rec in reversed(session.records):
        if rec.name.startswith(name):
            return rec
    raise LookupError(f"no move {name!r} was recorded")
