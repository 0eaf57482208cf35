"""The twin check (docs/design.md §9): a validation move N times on the rig and N trials on its
calibrated twin, the same controller on both, and the repeatable part of r - x_f the twin does not
explain as a replayable force, kept only if replaying it brings the twin closer to the rig.

**Like with like.** The controller is the paper's DSA controller designed from the *calibrated*
parameters (:func:`dsa_mj.design.make_design`), on the rig through the Rig interface only (a
:class:`~dsa_mj.identification.session.Session` per move: measured x_f and x_c, the lab rig's
supervisor) and on the twin (a seeded :class:`dsa_mj.sim.plant.Plant` with the calibrated RigParams,
trial j: the same friction map, the floor and the noise drawn afresh). Both records are the
interferometers' readings.

**What repeats.** One move's r - x_f carries its floor and noise, which no replay can reproduce (a
force estimated from one move put them into the twin: Tr1's error in motion 2.7x the rig's). So the
rig runs the move ``trials`` = N times (a lab rig's every move is a trial of its own; a simulated
rig's factory gives trial j), the twin N trials (trials 0..N-1), and what is compared is the means:
de = mean_j e_rig - mean_j e_twin, e = r - x_f. What is left of the randomness in de has the spectrum
P_n = S_rig / N + S_twin / N, S the between-trial spread of one side (sum_j |E_j - mean|^2 / (N - 1),
Welch): the rig's own repeatability, measured, and the twin's. The rest is what the model lacks and
repeats. A force d on the lens moves x_f through the loop's process sensitivity x_f = PS d (lens
force -> x_f, closed loop, in motion), so the equivalent force is

    D(f) = -G(f) dE(f) / PS(f),  G = max(0, 1 - a P_n / P_de)   (a Wiener gain, over-subtracting)

with both spectra smoothed over a sixth of an octave and a = ``OVER_SUBTRACTION``: only what rises
clearly above the randomness left is kept (a Welch ratio of two noisy spectra exceeds 1 by chance,
and 1/PS at low frequency turns a nanometre of chance into tens of millinewtons),
in the band ``band_hz`` (cosine tapers at its edges; outside it the force is 0: see DEFAULT_BAND_HZ
for why it starts at 30 Hz).
PS is measured on the twin, not modelled: the move runs twice on a noise-free copy of the twin
(no quantisation, no sensor noise, no floor; same seed), once with a white probe force on the lens
through the plant's replay hook (``[disturbance]``) while the carriage moves (held at rest by static
friction the loop is another one: a PS measured over the whole record, mostly at rest, made the
replay double the error in motion), and PS = S_{p,dx} / S_{pp} (Welch) from the difference of the
two x_f: exact where the loop is linear, and it includes the coarse loop's part.

**Kept only if it helps.** The twin then runs N fresh trials (N..2N-1, used for nothing else) with
and without the force. The replay is kept if the twin with it is closer to the rig in the mean
max |r - x_f| in motion than the twin without it (:func:`judge_replay`); only then is the force
saved per tick (dsa_mj/sim/replay.py, ``unexplained_<move>.npz``), for a configuration's
``[disturbance]`` table to replay. Either way :attr:`TwinCheck.replay_verdict` says which and by how
much.

Units: m, N, s, Hz.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dsa_mj.control.dsa import DSAController
from dsa_mj.design import make_design
from dsa_mj.identification.session import Envelope, MoveRecord, SequenceStopped, Session
from dsa_mj.loop import LoopLimits, run_loop
from dsa_mj.measure import spectra, timedomain
from dsa_mj.measure.frf import welch_frf
from dsa_mj.params import DisturbanceParams, RigParams
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.trajectory.moves import Trajectory
from dsa_mj.twin import DEFAULT_TWIN_TRIALS

#: what a validation move may do: the paper's moves (0.34 m/s) inside its travel and limits
VALIDATION_ENVELOPE = Envelope(v_max_m_per_s=0.4, rel_max_m=0.9e-3, F_c_max_N=240.0, u_f_max_V=10.0,
                               max_move_s=30.0)
PROBE_RMS_N = 1e-3  #: white probe force on the lens for PS, N rms (noise-free twin: any size is linear)
WELCH_NPERSEG = 4096  #: Welch segment for PS, P_de, P_n (0.2 s: a 4.9 Hz grid)
#: the equivalent force's band, Hz. Below ~30 Hz a lens force held for longer than the carriage
#: loop's time constant does something the rig's unexplained errors need not do: the coil cancels it,
#: the Kalman filter reads that effort as carriage motion F/k, the sliding-mode loop moves the carriage
#: (a 5 nm, 15 Hz mismatch of r - x_f "explained" this way moved the twin's x_f - x_c by 0.5 mm).
#: What lies below the band stays unexplained and is reported (``Unexplained.below_band_rms_m``).
DEFAULT_BAND_HZ = (30.0, 2000.0)
OVER_SUBTRACTION = 2.0  #: a in the gain: P_de must exceed a P_n before any of it is kept
DEFAULT_TRIALS = DEFAULT_TWIN_TRIALS  #: the moves on the rig and the trials on the twin (dsa_mj.twin)


@dataclass(frozen=True)
class MoveSummary:
    """One validation move: max |r - x_f| in motion, max |x_f - x_c|, static pp after arrival (m),
    the +-30 / +-10 nm settling times (s, nan if not settled)."""

    max_abs_error_motion_m: float
    max_abs_rel_m: float
    static_pp_m: float
    settling_30nm_s: float
    settling_10nm_s: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def summarise(e: np.ndarray, rel: np.ndarray, traj: Trajectory, fs: float,
              rest_s: float = 0.2) -> MoveSummary:
    """The summary of a move from its measured r - x_f and x_f - x_c (per tick)."""
    t = np.arange(e.size) / fs
    motion = (t >= traj.t0_s) & (t <= traj.t_end_s)
    rest = t >= max(traj.t_end_s, t[-1] - rest_s)
    arrived = t[-1] > traj.t_end_s
    return MoveSummary(
        max_abs_error_motion_m=float(np.max(np.abs(e[motion]))) if motion.any() else math.nan,
        max_abs_rel_m=float(np.max(np.abs(rel))),
        static_pp_m=timedomain.peak_to_peak(e[rest]) if arrived and rest.any() else math.nan,
        settling_30nm_s=timedomain.settling_time(t, e, 30e-9, traj.t_end_s) if arrived else math.nan,
        settling_10nm_s=timedomain.settling_time(t, e, 10e-9, traj.t_end_s) if arrived else math.nan)


def mean_summary(summaries: list[MoveSummary]) -> MoveSummary:
    """The mean over trials of each figure (a settling time: nan if any trial did not settle)."""
    return MoveSummary(**{f.name: float(np.mean([getattr(s, f.name) for s in summaries]))
                          for f in fields(MoveSummary)})


def run_on_rig(rig, params: RigParams, traj: Trajectory, duration_s: float, *, arm: bool = False,
               progress=None) -> MoveRecord:
    """The validation move on a rig through its interface (measured signals; its supervisor), the
    DSA controller designed from ``params``. Raises SequenceStopped if the move did not complete."""
    session = Session(rig, params, VALIDATION_ENVELOPE, arm=arm, progress=progress)
    try:
        ctrl = DSAController(make_design(params=params))
        return session.move(f"validation {traj.name or 'move'}", ctrl, traj, duration_s)
    finally:
        session.close()


def run_on_twin(params: RigParams, traj: Trajectory, duration_s: float, seed: int, *, ideal: bool = False,
                design_params: RigParams | None = None, trial: int = 0) -> dict[str, np.ndarray]:
    """The move on the twin (compiled loop), trial ``trial`` of its seed: measured e = r - x_f, x_f,
    x_f - x_c, the reference r and x_c (m per tick), the commands u_f, u_c (V).

    ideal: no quantisation, sensor noise or floor (for the probe runs). design_params: the RigParams
    the controller is designed from (default ``params``)."""
    from dsa_mj.sim.plant import Plant, PlantOptions  # MuJoCo only here

    opts = PlantOptions(floor=False, sensor_noise=False, quantise=False) if ideal else None
    plant = Plant(params, seed=seed, options=opts, trial=trial)
    design = make_design(params=design_params or params)
    res = run_loop(plant, DSAController(design), traj, duration_s, LoopLimits.from_rig(params))
    if not res.completed:
        raise SequenceStopped(f"twin {traj.name}: {res.reason.value}: {res.message}")
    return {"e": res["e"], "x_f": res["x_f_meas"], "rel": res["rel"], "u_f": res["u_f"], "u_c": res["u_c"],
            "r": res["r"], "x_c": res["x_c"]}


def process_sensitivity(params: RigParams, traj: Trajectory, duration_s: float, seed: int = 0,
                        probe_rms_N: float = PROBE_RMS_N) -> tuple[np.ndarray, np.ndarray]:
    """PS(f) = x_f / (lens force) of the twin's closed loop in motion (f in Hz, m/N complex): the probe
    acts while the carriage moves only (at rest, held by static friction, the loop is another one)."""
    fs = params.fs_hz
    n = round(duration_s * fs)
    t = np.arange(n) / fs
    moving = (t >= traj.t0_s) & (t <= traj.t_end_s)  # the loop in motion, not held at rest by friction
    probe = np.random.default_rng(seed + 7919).standard_normal(n) * probe_rms_N * moving
    base = run_on_twin(params, traj, duration_s, seed, ideal=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = save_lens_force(Path(tmp) / "probe.npz", probe, fs, "white probe force for PS")
        probed_params = replace(params, disturbance=DisturbanceParams(file=str(path), scale=1.0))
        probed = run_on_twin(probed_params, traj, duration_s, seed, ideal=True, design_params=params)
    dx = probed["x_f"] - base["x_f"]
    ps = welch_frf(probe, dx, fs, nperseg=min(WELCH_NPERSEG, n))
    return ps.f_hz, ps.H


def _on_grid(f_src: np.ndarray, H: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Complex H interpolated onto f: log-magnitude and unwrapped phase, linearly."""
    ok = np.isfinite(H) & (np.abs(H) > 0) & (f_src > 0)
    fs_, Hs = f_src[ok], H[ok]
    mag = np.exp(np.interp(f, fs_, np.log(np.abs(Hs))))
    ph = np.interp(f, fs_, np.unwrap(np.angle(Hs)))
    return mag * np.exp(1j * ph)


def _octave_smooth(f: np.ndarray, P: np.ndarray, fraction: float = 1 / 6) -> np.ndarray:
    """P averaged over [f 2^-fraction/2, f 2^fraction/2] at every f (at least the bin itself)."""
    c = np.concatenate(([0.0], np.cumsum(P)))
    r = 2 ** (fraction / 2)
    lo = np.searchsorted(f, f / r, side="left")
    hi = np.maximum(np.searchsorted(f, f * r, side="right"), lo + 1)
    return (c[hi] - c[lo]) / (hi - lo)


def _band_taper(f: np.ndarray, band_hz: tuple[float, float]) -> np.ndarray:
    """1 inside the band, raised-cosine over a third of an octave outside each edge, 0 beyond."""
    lo, hi = band_hz
    w = np.zeros_like(f)
    r = 2 ** (1 / 3)
    w[(f >= lo) & (f <= hi)] = 1.0
    low = (f >= lo / r) & (f < lo)
    w[low] = 0.5 * (1 - np.cos(np.pi * np.log(f[low] * r / lo) / np.log(r)))
    high = (f > hi) & (f <= hi * r)
    w[high] = 0.5 * (1 + np.cos(np.pi * np.log(f[high] / hi) / np.log(r)))
    return w


@dataclass(frozen=True)
class Unexplained:
    """The unexplained repeatable part of one validation move.

    de: mean e_rig - mean e_twin (m per tick); force_N: the equivalent lens force (N per tick); f_hz,
    PS: the process sensitivity used; gain: the Wiener gain on the FFT grid of the force (0..1);
    de_rms_m: rms of de; noise_rms_m: rms of the randomness left in it (the two sides' between-trial
    spreads over their trials: what a perfect twin would still leave); below_band_rms_m,
    in_band_rms_m: rms of de below the band and in it; band_hz; trials_rig, trials_twin: how many
    moves each mean is over."""

    de: np.ndarray
    force_N: np.ndarray
    f_hz: np.ndarray
    PS: np.ndarray
    gain: np.ndarray
    de_rms_m: float
    noise_rms_m: float
    below_band_rms_m: float
    in_band_rms_m: float
    band_hz: tuple[float, float]
    trials_rig: int
    trials_twin: int


def _spread_psd(trials: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(f, S, var): the between-trial spread of ``trials`` (trials x ticks) as one trial's random part,
    its PSD sum_j PSD(e_j - mean) / (N - 1) and its variance per tick (m^2)."""
    dev = trials - trials.mean(axis=0)
    f, S = spectra.psd(dev[0], fs, nperseg=nperseg)
    for d in dev[1:]:
        S = S + spectra.psd(d, fs, nperseg=nperseg)[1]
    n_tr = trials.shape[0]
    return f, S / (n_tr - 1), float(np.sum(dev**2) / ((n_tr - 1) * dev.shape[1]))


def unexplained_force(e_rig: np.ndarray, e_twin: np.ndarray, f_ps: np.ndarray, PS: np.ndarray, fs: float,
                      band_hz: tuple[float, float] = DEFAULT_BAND_HZ) -> Unexplained:
    """The equivalent lens force of mean e_rig - mean e_twin (see the module docstring). e_rig, e_twin:
    the rig's moves and the twin's trials, each (trials x ticks, at least 2 trials), m."""
    e_rig, e_twin = np.atleast_2d(e_rig), np.atleast_2d(e_twin)
    if e_rig.shape[0] < 2 or e_twin.shape[0] < 2:
        raise ValueError(f"unexplained_force: needs at least 2 trials on each side (a spread needs two), got "
                         f"{e_rig.shape[0]} on the rig and {e_twin.shape[0]} on the twin")
    n = min(e_rig.shape[1], e_twin.shape[1])
    e_rig, e_twin = e_rig[:, :n], e_twin[:, :n]
    de = e_rig.mean(axis=0) - e_twin.mean(axis=0)
    nperseg = min(WELCH_NPERSEG, n)
    f_w, P_de = spectra.psd(de, fs, nperseg=nperseg)
    _, S_rig, var_rig = _spread_psd(e_rig, fs, nperseg)
    _, S_twin, var_twin = _spread_psd(e_twin, fs, nperseg)
    P_n = S_rig / e_rig.shape[0] + S_twin / e_twin.shape[0]
    P_de, P_n = _octave_smooth(f_w, P_de), _octave_smooth(f_w, P_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        g_w = np.clip(1.0 - OVER_SUBTRACTION * P_n / P_de, 0.0, 1.0)
    g_w[~np.isfinite(g_w)] = 0.0
    m = 2 * n  # zero-padded: the loop's response to the force's end does not wrap onto its start
    f = np.fft.rfftfreq(m, 1 / fs)
    gain = np.interp(f, f_w, g_w) * _band_taper(f, band_hz)
    ps = _on_grid(f_ps, PS, np.maximum(f, f_ps[1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        D = np.where(gain > 0, -gain * np.fft.rfft(de, m) / ps, 0.0)
    force = np.fft.irfft(D, m)[:n]
    E = np.fft.rfft(de - de.mean())
    fe = np.fft.rfftfreq(n, 1 / fs)

    def rms(mask: np.ndarray) -> float:
        return float(np.std(np.fft.irfft(np.where(mask, E, 0.0), n)))

    noise_rms = math.sqrt(var_rig / e_rig.shape[0] + var_twin / e_twin.shape[0])
    return Unexplained(de=de, force_N=force, f_hz=f_ps, PS=PS, gain=gain, de_rms_m=float(np.std(de)),
                       noise_rms_m=noise_rms, below_band_rms_m=rms(fe < band_hz[0]),
                       in_band_rms_m=rms((fe >= band_hz[0]) & (fe <= band_hz[1])), band_hz=band_hz,
                       trials_rig=e_rig.shape[0], trials_twin=e_twin.shape[0])


def judge_replay(rig: MoveSummary, twin: MoveSummary, replay: MoveSummary) -> tuple[bool, str]:
    """(kept, why): the replay is kept if the twin with it is closer to the rig in max |r - x_f| in
    motion than the twin without it (each a mean over trials); ``why`` says so in nm either way."""
    key = "max_abs_error_motion_m"
    r, t, p = (getattr(s, key) for s in (rig, twin, replay))
    kept = bool(abs(p - r) < abs(t - r))
    word = "kept" if kept else "rejected"
    return kept, (f"replay {word}: twin {p * 1e9:.1f} nm vs rig {r * 1e9:.1f} nm "
                  f"(without replay {t * 1e9:.1f} nm), max |r - x_f| in motion")


#: the per-tick signals :attr:`TwinCheck.signals` keeps of each run (a subset of dsa_mj.loop.SIGNALS)
RUN_SIGNALS = ("r", "x_f_meas", "x_c", "e", "rel", "u_f", "u_c")


def _run_signals(r: np.ndarray, x_f: np.ndarray, x_c: np.ndarray, u_f: np.ndarray,
                 u_c: np.ndarray) -> dict[str, np.ndarray]:
    """:data:`RUN_SIGNALS` of one run from its measured positions (m) and commands (V), per tick."""
    n = min(r.size, x_f.size, x_c.size, u_f.size, u_c.size)
    r, x_f, x_c = r[:n], x_f[:n], x_c[:n]
    return {"r": r, "x_f_meas": x_f, "x_c": x_c, "e": r - x_f, "rel": x_f - x_c, "u_f": u_f[:n],
            "u_c": u_c[:n]}


@dataclass(frozen=True)
class TwinCheck:
    """One trajectory N times on the rig and on the twin: summaries (means over the trials), the
    unexplained repeatable part, whether its replay is kept and its file (None if rejected or no
    out_dir), and what the replay leaves (``replay_rms_m``: rms of mean e_rig - mean e_twin with the
    force replayed, on the fresh trials).

    rig: the rig's N moves; twin, replay: the twin's N fresh trials without and with the force;
    replay_kept, replay_verdict: :func:`judge_replay`'s. signals: the first run of each side's
    measured signals per tick (:data:`RUN_SIGNALS`), by side: "rig", "twin", "replay" (for a
    recording of the runs side by side)."""

    name: str
    rig: MoveSummary
    twin: MoveSummary
    unexplained: Unexplained
    file: Path | None
    replay: MoveSummary
    replay_rms_m: float
    replay_kept: bool
    replay_verdict: str
    trials: int
    signals: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def table_rows(self) -> list[tuple[str, float, float, float]]:
        """(quantity, rig, twin, twin with the replay) in SI units."""
        rows = []
        for key in ("max_abs_error_motion_m", "max_abs_rel_m", "static_pp_m", "settling_30nm_s",
                    "settling_10nm_s"):
            rows.append((key, getattr(self.rig, key), getattr(self.twin, key), getattr(self.replay, key)))
        u = self.unexplained
        rows.append(("unexplained_rms_m", u.de_rms_m, u.noise_rms_m, self.replay_rms_m))
        return rows


def _twin_runs(params: RigParams, traj: Trajectory, duration_s: float, seed: int, trials: range,
               design_params: RigParams | None = None) -> list[dict[str, np.ndarray]]:
    return [run_on_twin(params, traj, duration_s, seed, design_params=design_params, trial=j) for j in trials]


def _stack(runs: list[dict[str, np.ndarray]], key: str) -> np.ndarray:
    n = min(r[key].size for r in runs)
    return np.stack([r[key][:n] for r in runs])


def twin_check(rig: Callable[[int], object], params: RigParams, traj: Trajectory, duration_s: float,
               out_dir: str | Path | None = None, *, seed: int = 0, arm: bool = False,
               band_hz: tuple[float, float] = DEFAULT_BAND_HZ, trials: int = DEFAULT_TRIALS,
               progress=None) -> TwinCheck:
    """Run ``traj`` ``trials`` times on the rig (``rig(j)``: a fresh rig for move j, a lab rig's
    connection or a simulated rig's trial j) and on the twin ``params``; the equivalent force of the
    repeatable part the twin misses, judged on fresh twin trials and, if kept, saved as
    ``out_dir/unexplained_<name>.npz`` (module docstring)."""
    if not callable(rig):
        raise TypeError(f"twin_check: rig must be a callable trial -> rig (a fresh rig per move), got "
                        f"{type(rig).__name__}")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 2:
        raise ValueError(f"twin_check: trials must be an integer >= 2 (a spread needs two), got {trials!r}")
    fs = params.fs_hz
    recs = []
    for j in range(trials):
        if progress is not None:
            progress(f"{traj.name}: move {j + 1} / {trials} on the rig")
        recs.append(run_on_rig(rig(j), params, traj, duration_s, arm=arm, progress=progress))
    rig_runs = [{"e": r["r"] - r["x_f"], "rel": r["x_f"] - r["x_c"]} for r in recs]
    est = _twin_runs(params, traj, duration_s, seed, range(trials))
    f_ps, PS = process_sensitivity(params, traj, duration_s, seed)
    un = unexplained_force(_stack(rig_runs, "e"), _stack(est, "e"), f_ps, PS, fs, band_hz)
    fresh = range(trials, 2 * trials)  # judged on trials the estimate did not see
    twin = _twin_runs(params, traj, duration_s, seed, fresh)
    with tempfile.TemporaryDirectory() as tmp:
        p = save_lens_force(Path(tmp) / "f.npz", un.force_N, fs, "")
        replayed = _twin_runs(replace(params, disturbance=DisturbanceParams(file=str(p))), traj, duration_s,
                              seed, fresh, design_params=params)
    rig_s = mean_summary([summarise(r["e"], r["rel"], traj, fs) for r in rig_runs])
    twin_s = mean_summary([summarise(r["e"], r["rel"], traj, fs) for r in twin])
    rep_s = mean_summary([summarise(r["e"], r["rel"], traj, fs) for r in replayed])
    kept, verdict = judge_replay(rig_s, twin_s, rep_s)
    e_rig, e_rep = _stack(rig_runs, "e").mean(axis=0), _stack(replayed, "e").mean(axis=0)
    n = min(e_rig.size, e_rep.size)
    name = (traj.name or "move").lower()
    path = None
    if kept and out_dir is not None:
        path = save_lens_force(Path(out_dir) / f"unexplained_{name}.npz", un.force_N, fs,
                               f"unexplained lens force of {traj.name} (twin check, mean of {trials} moves, "
                               f"band {band_hz} Hz; {verdict})")
    rec, tw, rp = recs[0], twin[0], replayed[0]
    signals = {"rig": _run_signals(rec["r"], rec["x_f"], rec["x_c"], rec["u_f"], rec["u_c"]),
               "twin": _run_signals(tw["r"], tw["x_f"], tw["x_c"], tw["u_f"], tw["u_c"]),
               "replay": _run_signals(rp["r"], rp["x_f"], rp["x_c"], rp["u_f"], rp["u_c"])}
    return TwinCheck(name=name, rig=rig_s, twin=twin_s, unexplained=un, file=path, replay=rep_s,
                     replay_rms_m=float(np.std(e_rig[:n] - e_rep[:n])), replay_kept=kept,
                     replay_verdict=verdict, trials=trials, signals=signals)
