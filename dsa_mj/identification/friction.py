"""The bearings' friction along the rail from the motor's own force (Sec. 3.4, Fig. 6), on any rig.

**Sliding friction along the rail.** The carriage is driven out and back along the travel at a slow
constant velocity (:class:`~dsa_mj.identification.controllers.CarriageTracker`: a PID on the
evaluation interferometer). The force balance on the carriage, (3) and (7),

    K_ac u_c = m_c x_c'' + d_c(x_c, sign v) + g(x_c)

holds at every instant, whatever the controller does; d_c is the friction (it changes sign with
the direction of motion), g a force that does not (the motor's cogging, a tilt of the rail, a cable).
So the estimate d = LPF[K_ac u_c - m_c x_c''] (the same zero-phase low-pass on both terms; x_c'' from
the evaluation interferometer) is mapped onto positions for each direction wherever the carriage
slides at half the cruise speed or more (the tracking loop's transients included: the balance holds
whatever the controller does), and

    friction(x) = (d_out(x) - d_back(x)) / 2,     g(x) = (d_out(x) + d_back(x)) / 2;

at the two ends, where only one direction slid, that one with g held at its nearest value. The
moves span the travel but a millimetre at each end: the twin's validation moves (Tr1, Tr2) start
and stop there, and its friction beyond the map is the map's end value.

K_ac comes from the coarse FRF (dsa_mj.identification.coarse), m_c is given.

**Breakaway from starts.** From rest at several positions the reference starts a slow ramp; the PID
builds up force until the carriage slips. The breakaway force is the largest d (less the position's
g) before the carriage has travelled ``slip_m``, well past the bearings' elastic pre-rolling range.

**How this differs from the paper's push test** (motor off, the carriage pushed through a force gauge,
the force at the onset of sliding, 200 positions): the push test reads the *static* (breakaway)
friction plus whatever else resists the push (cogging included: it does not vanish with the motor
off), through a gauge's onset threshold; the moves here read the *sliding* (Coulomb) friction at the
cruise speed along the whole rail, with cogging and other direction-independent forces separated
out, through K_ac (so a K_ac error scales them), and the breakaway only where a move starts. On the
simulated rig, whose friction is pure Coulomb by default (static = sliding), the three agree within
a few per cent (tests/test_identification.py checks it); a rig with a Stribeck drop (sliding below
static) shows it as breakaway / sliding > 1, and its push-test histogram then sits above this map.

Units: m, s, N, V, kg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from dsa_mj.identification.controllers import CarriageTracker
from dsa_mj.identification.session import MoveRecord, SequenceStopped, Session
from dsa_mj.trajectory.moves import linear_acceleration

#: zero-phase low-pass on the force balance along the rail, Hz: its spatial smoothing is v / LPF,
#: 0.25 mm at 50 mm/s. The twin's error in motion at 0.33 m/s depends on the friction's detail at that
#: scale: the simulated rig's map is piecewise linear between knots 0.6 mm apart, and a map smoothed
#: over 1.7 mm (30 Hz) gave a twin with half the rig's Tr2 error in motion; the quantisation noise of
#: x_c'' rises as f^2.5 and is still ~0.01 N on m_c x_c'' at 200 Hz
FORCE_LPF_HZ = 200.0
#: the same at a start: a static-to-sliding drop lasts ~1 ms (the carriage reaches the Stribeck
#: speed that fast) and reaches the carriage through its ~350 Hz contact; x_c'' from 1.25 nm counts
#: low-passed at 1 kHz is still ~0.04 N of noise on m_c x_c''
START_LPF_HZ = 1000.0


@dataclass(frozen=True)
class FrictionPlan:
    """speed_m_per_s: cruise speed of the out-and-back moves; margin_m: kept from the travel's ends;
    t_acc_s: their acceleration time; bandwidth_hz: the tracking PID's; lpf_hz: the low-pass on the
    force balance (FORCE_LPF_HZ); grid_m: the position grid of the map (finer than speed / lpf_hz);
    starts: breakaway starts (spread over the travel); start_speed_m_per_s, start_move_m: the ramp of
    each start; slip_m: travel after which a start has broken away."""

    speed_m_per_s: float = 0.02
    margin_m: float = 1e-3
    t_acc_s: float = 0.1
    bandwidth_hz: float = 20.0
    lpf_hz: float = FORCE_LPF_HZ
    grid_m: float = 0.1e-3
    starts: int = 8
    start_speed_m_per_s: float = 0.005
    start_move_m: float = 1.0e-3
    slip_m: float = 0.3e-3


@dataclass(frozen=True)
class FrictionResult:
    """The friction map and its statistics (N), the direction-independent force g(x), the starts.

    x_m: the grid; friction_N, g_N: on it; mean/std/min/max of friction_N; breakaway_N (g removed)
    at the positions where each start broke away, start_x_m, with the sliding friction there
    (sliding_at_starts_N)."""

    x_m: np.ndarray
    friction_N: np.ndarray
    g_N: np.ndarray
    mean_N: float
    std_N: float
    min_N: float
    max_N: float
    start_x_m: np.ndarray
    breakaway_N: np.ndarray
    sliding_at_starts_N: np.ndarray
    K_ac_N_per_V: float
    m_c_kg: float
    speed_m_per_s: float

    @property
    def breakaway_to_sliding(self) -> float:
        """Mean breakaway / sliding friction at the starts (1: pure Coulomb; > 1: a Stribeck drop)."""
        ok = np.isfinite(self.breakaway_N) & (self.sliding_at_starts_N > 0)
        return float(np.mean(self.breakaway_N[ok] / self.sliding_at_starts_N[ok])) if ok.any() else math.nan


def force_balance(rec: MoveRecord, K_ac: float, m_c: float, fs: float,
                  lpf_hz: float = FORCE_LPF_HZ) -> np.ndarray:
    """d(t) = LPF[K_ac u_c - m_c x_c''] (N) per tick of a move (zero-phase 2nd-order Butterworth)."""
    x = rec["x_c"]
    a = np.zeros_like(x)
    a[1:-1] = (x[2:] - 2 * x[1:-1] + x[:-2]) * fs * fs  # x_c'' at tick n (central)
    b, aa = signal.butter(2, lpf_hz, fs=fs)
    return signal.filtfilt(b, aa, K_ac * rec["u_c"] - m_c * a)


def sliding_ticks(rec: MoveRecord, direction: float, speed_m_per_s: float, fs: float,
                  lpf_hz: float = FORCE_LPF_HZ) -> slice:
    """The ticks of a move where the carriage slides in ``direction`` (+1, -1) at half the cruise
    speed or more (x_c' low-passed as the force balance): the longest such run. The force balance
    holds whatever the tracking loop does, so its transients after the acceleration count; the start
    (the bearings' elastic pre-rolling, no sliding yet) and the stop do not. Empty if none."""
    x = rec["x_c"]
    v = np.gradient(x) * fs
    b, a = signal.butter(2, lpf_hz, fs=fs)
    fast = direction * signal.filtfilt(b, a, v) >= 0.5 * speed_m_per_s
    edges = np.flatnonzero(np.diff(np.concatenate(([0], fast.astype(np.int8), [0]))))
    if edges.size == 0:
        return slice(0, 0)
    starts, ends = edges[0::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return slice(int(starts[k]), int(ends[k]))


def _start(session: Session, x0: float, plan: FrictionPlan, K_ac: float, m_c: float,
           index: int) -> tuple[float, float]:
    """One start at x0: (breakaway force N, position where it broke away m)."""
    fs = session.fs
    t_acc = 0.02
    duration = plan.start_move_m / plan.start_speed_m_per_s + t_acc
    traj = linear_acceleration(plan.start_move_m, t_acc, duration - 2 * t_acc, t0_s=0.03, start_m=x0)
    ctrl = CarriageTracker(m_c, session.prior.coarse.K_ac_N_per_V, fs, plan.bandwidth_hz)
    rec = session.move(f"breakaway start {index + 1}/{plan.starts}", ctrl, traj, traj.t_end_s + 0.02)
    d = force_balance(rec, K_ac, m_c, fs, START_LPF_HZ)
    moved = np.flatnonzero(rec["x_c"] - rec["x_c"][0] > plan.slip_m)
    if moved.size == 0:
        return math.nan, x0
    end = int(moved[0])
    i = int(np.argmax(d[:end]))
    return float(d[i]), float(rec["x_c"][i])


def friction_map(session: Session, K_ac_N_per_V: float, m_c_kg: float | None = None,
                 plan: FrictionPlan | None = None) -> FrictionResult:
    """The out-and-back moves and the friction map (no starts yet: see :func:`breakaway_starts`)."""
    plan = plan or FrictionPlan()
    fs, prior = session.fs, session.prior
    m_c = prior.coarse.m_c_kg if m_c_kg is None else m_c_kg
    lo, hi = session.envelope.travel_m
    a, b = lo + plan.margin_m, hi - plan.margin_m
    L = b - a
    t_const = L / plan.speed_m_per_s - plan.t_acc_s
    maps = []
    for name, start, dist in (("out", a, L), ("back", b, -L)):
        traj = linear_acceleration(dist, plan.t_acc_s, t_const, t0_s=0.05, start_m=start)
        ctrl = CarriageTracker(m_c, prior.coarse.K_ac_N_per_V, fs, plan.bandwidth_hz)
        rec = session.move(f"friction along the rail, {name}", ctrl, traj, traj.t_end_s + 0.05)
        d = force_balance(rec, K_ac_N_per_V, m_c, fs, plan.lpf_hz)
        sl = sliding_ticks(rec, math.copysign(1.0, dist), plan.speed_m_per_s, fs, plan.lpf_hz)
        x, dd = rec["x_c"][sl], d[sl]
        if x.size < 2:
            raise SequenceStopped(f"friction along the rail, {name}: the carriage never slid at "
                                  f"{0.5 * plan.speed_m_per_s * 1e3:g} mm/s")
        order = np.argsort(x, kind="stable")
        maps.append((x[order], dd[order]))
    friction, g, grid = _combine(maps, plan.grid_m)
    empty = np.zeros(0)
    return FrictionResult(x_m=grid, friction_N=friction, g_N=g, mean_N=float(friction.mean()),
                          std_N=float(friction.std(ddof=1)), min_N=float(friction.min()),
                          max_N=float(friction.max()), start_x_m=empty, breakaway_N=empty,
                          sliding_at_starts_N=empty, K_ac_N_per_V=K_ac_N_per_V, m_c_kg=m_c,
                          speed_m_per_s=plan.speed_m_per_s)


def _combine(maps: list[tuple[np.ndarray, np.ndarray]],
             grid_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(friction, g, grid) from the out and back force balances (x sorted, N). Where both moves
    slid, friction = (d_out - d_back) / 2 and g = (d_out + d_back) / 2; where only one did (the
    ends: each direction starts sliding a little later than the other stops), that one with g held
    at its nearest value from both."""
    (x_o, d_o), (x_b, d_b) = maps
    lo, hi = max(x_o[0], x_b[0]), min(x_o[-1], x_b[-1])
    grid = np.arange(min(x_o[0], x_b[0]), max(x_o[-1], x_b[-1]), grid_m)
    both = (grid >= lo) & (grid <= hi)
    if np.count_nonzero(both) < 2:
        raise SequenceStopped("friction along the rail: the out and back moves slid over no common stretch")
    F_o, F_b = np.interp(grid, x_o, d_o), np.interp(grid, x_b, d_b)
    g = np.interp(grid, grid[both], 0.5 * (F_o + F_b)[both])  # the end values beyond the common stretch
    friction = np.where(grid < lo, np.where(x_o[0] > x_b[0], g - F_b, F_o - g),
                        np.where(grid > hi, np.where(x_o[-1] > x_b[-1], F_o - g, g - F_b), 0.5 * (F_o - F_b)))
    return friction, g, grid


def breakaway_starts(session: Session, fmap: FrictionResult,
                     plan: FrictionPlan | None = None) -> FrictionResult:
    """``plan.starts`` starts spread over the mapped stretch; ``fmap`` with their breakaway forces.

    A start that does not complete raises SequenceStopped (the map stays the caller's)."""
    plan = plan or FrictionPlan()
    a, b = float(fmap.x_m[0]), float(fmap.x_m[-1])
    xs = np.linspace(a, b - 2 * plan.start_move_m, plan.starts) if plan.starts else np.zeros(0)
    brk, at, where = np.full(xs.size, np.nan), np.full(xs.size, np.nan), xs.copy()
    for i, x0 in enumerate(xs):
        f_i, where[i] = _start(session, float(x0), plan, fmap.K_ac_N_per_V, fmap.m_c_kg, i)
        brk[i] = f_i - np.interp(where[i], fmap.x_m, fmap.g_N)
        at[i] = np.interp(where[i], fmap.x_m, fmap.friction_N)
    return replace(fmap, start_x_m=where, breakaway_N=brk, sliding_at_starts_N=at)
