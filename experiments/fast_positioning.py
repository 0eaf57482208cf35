"""Figs. 14-16 and Table 2: fast 100 mm positioning with the proposed control (tamed PID + SMC).

Tr1 (linear acceleration, 400 ms) and Tr2 (minimum jerk, 550 ms) on 2.5 s records with the move
starting at 0.5 s, as in Fig. 14. Per trajectory: the settling and positioning times of Table 2
in +-30 nm and +-10 nm (``dsa_mj.measure.timedomain``, on the measured r - x_f), the static precision and the
coarse input at rest (last second of the record), the error in motion, x_f - x_c, the Kalman
filter's error on x_c (Fig. 15), the peak speed and force, and the PSD of r - x_f between 1.1 s
and 1.8 s (Fig. 16).

``--trajectory FILE`` adds a third run: the move of a move file (``dsa_mj.trajectory.optimal``,
e.g. fastest_move's best_move.toml), measured and checked like Tr1 and Tr2 (run ``move``).

Windows (s, absolute record time): motion = [t0, t_arrival]; rest = the last ``REST_S`` of the
record (the paper's "after the repositioning (1.2-2.5 s)" once the +-10 nm band is reached).
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dsa_mj import paper
from dsa_mj.control.dsa import DSAController
from dsa_mj.identification.simulated import record_open_loop
from dsa_mj.loop import LoopResult, StopReason
from dsa_mj.measure import spectra, timedomain
from dsa_mj.params import ConfigError
from dsa_mj.record import FIG14_ERROR_RANGE_M, FIG14_STATIC_RANGE_M, FIG15_ESTIMATE_RANGE_M, STROKE_RANGE_M
from dsa_mj.trajectory.moves import Trajectory, tr1, tr2
from dsa_mj.trajectory.optimal import check_move_fits_rig, load_move
from dsa_mj.units import psd_scale, quantity
from experiments.common import Check, Result, RunContext
from experiments.plotting import plot_psd, plot_signal, set_time_axis
from experiments.registry import Claim, Experiment, Row

#: how often a rig holds "+-30 nm in 420 ms" (Table 2: Tr1 in 411 ms)
TR1_POSITIONING_30NM_CLAIM_S = 0.420

#: why the dynamic rows differ from the paper (README, "Reproduction"; models/dsa.xml, frame block)
QUIET_RIG_NOTE = (
    "the simulated rig is quieter in motion than the paper's: no plausible mechanism tried gives a slow "
    "Tr1 tail or ~500 nm errors (frame mode 3-25 kg, rail on the ground, head mount, mount modes, "
    "rocking, Stribeck, suspension creep/hysteresis, model mismatch: the Kalman/SMC loop damps or "
    "destabilises every mode x_f sees; README, Reproduction); the real rig's disturbances in motion "
    "are unknown")

EXPERIMENT = Experiment(
    paper="Figs. 14, 15, 16, Table 2",
    description="Tr1 (linear acceleration) and Tr2 (minimum jerk) over 100 mm with tamed PID + SMC",
    runs=("tr1", "tr2"),
    dynamic=True,
    blueprint="fig14_16",
    trajectory_run="move",
    rows=(Row("static_precision", "static precision", "+-2.5 nm pp; u_c flat at rest"),
          Row("disturbance_reduction", "disturbance reduction", "98 %"),
          Row("tr12_relative", "Tr1/Tr2 x_f - x_c", "well inside +-1 mm, no end-stop contact"),
          Row("table2", "Table 2", "Tr1 11 / 571 ms, Tr2 0 / 45 ms", reason=QUIET_RIG_NOTE),
          Row("error_in_motion", "error in motion", "~+-500 nm", reason=QUIET_RIG_NOTE),
          Row("kalman_error", "Kalman error on x_c", "sub-um static, tens of um in motion"),
          Row("speed_limit", "speed limit", "0.33 / 0.34 m/s < 0.40 m/s")),
    claims=(Claim("static precision within +-2.5 nm, u_c flat at rest", rows=("static_precision",)),
            Claim(f"Tr1 in +-30 nm within {TR1_POSITIONING_30NM_CLAIM_S * 1e3:.0f} ms of its start (Table 2: "
                  f"{paper.TABLE2['tr1']['positioning_30nm_s'] * 1e3:.0f} ms)",
                  column="tr1.positioning_30nm_s", at_most=TR1_POSITIONING_30NM_CLAIM_S),
            Claim("x_f - x_c < 0.5 mm, no end-stop contact", rows=("tr12_relative",)),
            Claim("speed < 0.40 m/s, the interferometer's limit, no lock loss", rows=("speed_limit",))),
    takes_controller=True,
)

T0_S = 0.5  # Fig. 14: at rest for 0.5 s, then the move
RECORD_S = 2.5  # Fig. 14's record length
REST_S = 1.0  # the last second of the record is "at rest"
PSD_WINDOW_S = (1.1, 1.8)  # Fig. 16
PSD_NPERSEG = 4096  # ~4.9 Hz resolution, 5 averages (50 % overlap) over the 0.7 s window
HIGH_BAND_HZ = 100.0  # Sec. 5.3: "higher PSD after 100 Hz" with Tr1
BANDS_M = {"30nm": 30e-9, "10nm": 10e-9}  # Table 2's error bands
SMOKE_T0_S = 0.05
SMOKE_RECORD_S = 0.3
TRAJECTORIES = {"tr1": tr1, "tr2": tr2}  # one per declared run

#: "98 %" is stated to the percent: 1 - 2.5/130 = 98.1 %; a reduction that rounds to 98 % agrees
DISTURBANCE_REDUCTION_MIN = 0.975
REL_MAX_M = 0.5e-3  # docs/design.md §6: x_f - x_c well inside the +-1 mm stroke
MUCH_LONGER_S = 0.1  # "much longer": Tr1's +-10 nm settling exceeds Tr2's by >= 100 ms and 3 x
MUCH_LONGER_FACTOR = 3.0
ORDER_OF_MAGNITUDE = 10**0.5  # "same order": within a factor sqrt(10) either way
# u_c "flat" at rest: its pp over the last REST_S below this fraction of the mean breakaway
# friction (expressed in volts); hunting = an oscillation: the total variation of u_c (5 ms
# averages) exceeds HUNTING_TV_RATIO times its pp (a monotone settle has ratio 1).
U_C_FLAT_FRACTION = 0.05
HUNTING_TV_RATIO = 3.0
SMOOTH_S = 5e-3


def _window(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (t >= lo) & (t <= hi)


def _max_abs(x: np.ndarray) -> float:
    return timedomain.max_abs(x) if x.size else math.nan


def _smoothed(x: np.ndarray, n: int) -> np.ndarray:
    n = max(1, min(n, x.size))
    return x[: x.size // n * n].reshape(-1, n).mean(axis=1)


def evaluate(res: LoopResult, traj: Trajectory, K_ac_N_per_V: float) -> dict:
    """The keys of docs/design.md §5 for one run (SI units), nan where the record does not reach.

    res: the loop's result (measured e = r - x_f; true x_f, x_c; Kalman xhat_c). traj: its
    reference (t0_s, t_end_s). K_ac_N_per_V: to turn u_c into the coarse force.
    """
    t, e = res.t, res["e"]
    t_end = t[-1] if t.size else 0.0
    arrived = res.completed and traj.t_end_s <= t_end
    out: dict = {}
    for band, width in BANDS_M.items():
        s = timedomain.settling_time(t, e, width, traj.t_end_s) if arrived else math.nan
        out[f"settling_{band}_s"] = s
        out[f"positioning_{band}_s"] = (traj.t_end_s - traj.t0_s) + s
    motion = _window(t, traj.t0_s, traj.t_end_s)
    rest = t >= t_end - REST_S if arrived and t_end - traj.t_end_s >= REST_S else t < traj.t0_s
    kf_err = res["xhat_c"] - res["x_c"]
    out["static_pp_m"] = timedomain.peak_to_peak(e[rest]) if rest.any() else math.nan
    out["max_abs_error_motion_m"] = _max_abs(e[motion])
    out["max_abs_rel_m"] = _max_abs(res["rel"])
    out["kf_error_static_m"] = _max_abs(kf_err[rest])
    out["kf_error_motion_m"] = _max_abs(kf_err[motion])
    v_f = np.diff(res["x_f"]) * res.fs  # true x_f: the speed the interferometer sees
    out["max_speed_m_per_s"] = _max_abs(v_f)
    out["max_force_N"] = _max_abs(res["u_c"]) * K_ac_N_per_V
    u_rest = res["u_c"][rest]
    out["u_c_pp_rest_V"] = timedomain.peak_to_peak(u_rest) if u_rest.size else math.nan
    u_s = _smoothed(u_rest, round(SMOOTH_S * res.fs)) if u_rest.size else u_rest
    out["u_c_total_variation_rest_V"] = float(np.abs(np.diff(u_s)).sum()) if u_s.size > 1 else math.nan
    out["rest_window_s"] = [float(t[rest][0]), float(t[rest][-1])] if rest.any() else None
    out["stop"] = res.reason.value
    out["end_stop"] = res.reason is StopReason.END_STOP
    return out


def error_psd(res: LoopResult) -> tuple[np.ndarray, np.ndarray] | None:
    """Welch PSD of r - x_f over PSD_WINDOW_S (Fig. 16): (f in Hz, m^2/Hz), or None if not recorded."""
    sel = _window(res.t, *PSD_WINDOW_S)
    if not res.completed or res.t[-1] < PSD_WINDOW_S[1] or sel.sum() < PSD_NPERSEG:
        return None
    return spectra.psd(res["e"][sel], res.fs, nperseg=PSD_NPERSEG)


def log_error_psd(rec, f: np.ndarray, P: np.ndarray) -> None:
    """Fig. 16's PSD of r - x_f (f in Hz, P in m^2/Hz) as the series ``psd``, shown in nm^2/Hz."""
    rec.log_series("psd", f, P, names=("r_minus_x_f",), x_label="f", x_unit="Hz", y_unit="m^2/Hz",
                   y_display=psd_scale("error"))


def run(ctx: RunContext) -> Result:
    t0, record = (SMOKE_T0_S, SMOKE_RECORD_S) if ctx.smoke else (T0_S, RECORD_S)
    trajs: dict[str, Trajectory] = {name: TRAJECTORIES[name](t0_s=t0) for name in EXPERIMENT.runs}
    if ctx.options.trajectory is not None:
        # before any run, on the simulation and the lab rig alike; the CLI prints a ConfigError
        # on one line and exits 2
        try:
            move = load_move(ctx.options.trajectory, t0_s=t0, name="move file")
        except (OSError, ValueError) as e:
            raise ConfigError(f"{ctx.name}: --trajectory: {e}") from None
        try:
            check_move_fits_rig(move, ctx.params)
        except ConfigError as e:
            raise ConfigError(f"{ctx.name}: --trajectory: {ctx.options.trajectory}: {e}") from None
        trajs[EXPERIMENT.trajectory_run] = move
    runs: dict[str, LoopResult] = {}
    psds: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
    with ctx.recorder(t0_s=t0, record_s=record) as rec:
        for name, traj in trajs.items():
            ctx.progress(f"{traj.name}: {record:.2f} s record, move from {t0:g} s")
            run_rec = rec.run(name)
            runs[name] = ctx.simulate(ctx.controller(DSAController), traj, record, recorder=run_rec)
            psds[name] = error_psd(runs[name])
            if psds[name] is not None:
                log_error_psd(run_rec, *psds[name])
    K_ac = ctx.params.coarse.K_ac_N_per_V
    sim: dict = {name: evaluate(runs[name], trajs[name], K_ac) for name in trajs}
    sim["open_loop_half_range_m"] = _open_loop_half_range(ctx, trajs["tr1"].end_m)
    for name, p in psds.items():
        sim[name]["psd_power_above_100hz_m2"] = (spectra.band_power(*p, HIGH_BAND_HZ, math.inf)
                                                 if p is not None else math.nan)
    sim["t0_s"], sim["record_s"] = t0, record
    sim["table2_paper"] = paper.TABLE2
    checks = _checks(ctx, sim, trajs)
    notes = [_table2_text(sim)]
    if ctx.smoke:
        notes.append(f"smoke mode: {record:.2f} s records; the moves do not arrive, so the settling "
                     "times are nan and the checks are for the full run only")
    if ctx.draws_figures:
        _fig14(ctx, runs, trajs)
        _fig15(ctx, runs, trajs)
        _fig16(ctx, psds)
    return Result(sim=sim, checks=checks, notes=notes)


def _open_loop_half_range(ctx: RunContext, x_c0: float) -> float:
    """Half range (m) of x_f with both actuators off on the same seeded rig at the target
    position: what the loop's static precision is compared with (Sec. 5.2, 98 %). On a lab rig
    (no ground truth to spare) the paper's +-130 nm stands in."""
    if ctx.options.rig:
        return paper.OPEN_LOOP_HALF_RANGE_M
    plant = ctx.make_plant()
    x = record_open_loop(plant, round((0.25 if ctx.smoke else 2.0) * plant.fs), x_c0)
    return 0.5 * timedomain.peak_to_peak(x - x.mean())


#: why a run that lost lock fails the speed check whatever its recorded peak (dsa_mj/sim/plant.py, sample)
LOCK_LOSS_NOTE = (
    "the run stopped on lock loss (StopReason.LOCK_LOSS): an interferometer head's instantaneous speed "
    "exceeded the lock limit on the tick that tripped, which is not recorded, so the recorded peak "
    "speed of x_f understates it")


def lost_lock(stop: str) -> bool:
    """Did a run stop on lock loss? stop: its stop reason's value (``evaluate``'s "stop")."""
    return stop == StopReason.LOCK_LOSS.value


def speed_within_lock(run: dict, limit_m_per_s: float) -> bool:
    """The recorded peak speed of x_f below ``limit_m_per_s`` and no lock lost: the lock trips on
    the heads' instantaneous speed at a tick the record does not hold (``LOCK_LOSS_NOTE``)."""
    return not lost_lock(run["stop"]) and run["max_speed_m_per_s"] < limit_m_per_s


def _checks(ctx: RunContext, sim: dict, trajs: dict[str, Trajectory]) -> list[Check]:
    tr_1, tr_2 = sim["tr1"], sim["tr2"]
    params = ctx.params
    flat_V = U_C_FLAT_FRACTION * params.friction.mean_N / params.coarse.K_ac_N_per_V
    v_lock = params.sensor.v_max_m_per_s
    table2 = paper.TABLE2
    stroke, rel_max = quantity(paper.FINE_STROKE_M, "relative"), quantity(REL_MAX_M, "relative")
    kf_max = quantity(paper.KF_STATIC_M, "error")
    checks = []
    for name in trajs:
        s, label = sim[name], trajs[name].name
        checks += [
            Check("static_precision", f"{label} static precision r - x_f (pp)", paper.STATIC_PP_M,
                  s["static_pp_m"], "m", f"<= {quantity(paper.STATIC_PP_M, 'error')}",
                  bool(timedomain.within(s["static_pp_m"], paper.STATIC_PP_M))),
            Check("static_precision", f"{label} u_c flat at rest (pp)", "flat", s["u_c_pp_rest_V"], "V",
                  f"<= {quantity(flat_V, 'voltage')}", s["u_c_pp_rest_V"] <= flat_V),
            Check("static_precision", f"{label} u_c at rest: no hunting (total variation / pp)", "no hunting",
                  s["u_c_total_variation_rest_V"] / max(s["u_c_pp_rest_V"], 1e-12), "-",
                  f"<= {HUNTING_TV_RATIO:g} or pp <= {quantity(flat_V, 'voltage')}",
                  s["u_c_pp_rest_V"] <= flat_V
                  or s["u_c_total_variation_rest_V"] <= HUNTING_TV_RATIO * s["u_c_pp_rest_V"]),
            Check("tr12_relative", f"{label} x_f - x_c", f"well inside +-{stroke}", s["max_abs_rel_m"], "m",
                  f"< {rel_max}", s["max_abs_rel_m"] < REL_MAX_M),
            Check("tr12_relative", f"{label} no end-stop contact, run completes", "completed", s["stop"], "-",
                  "no stop", s["stop"] == StopReason.COMPLETED.value),
            Check("kalman_error", f"{label} Kalman error on x_c at rest", f"< {kf_max}",
                  s["kf_error_static_m"], "m", f"< {kf_max}",
                  s["kf_error_static_m"] < paper.KF_STATIC_M),
            Check("speed_limit", f"{label} max speed of x_f (lock limit {v_lock:g})",
                  table2.get(name, {}).get("max_speed_m_per_s", f"< {v_lock:g} m/s"), s["max_speed_m_per_s"],
                  "m/s", f"< {v_lock:g} m/s", speed_within_lock(s, v_lock),
                  note=LOCK_LOSS_NOTE if lost_lock(s["stop"]) else ""),
            Check("error_in_motion", f"{label} error in motion", paper.ERROR_MOTION_M,
                  s["max_abs_error_motion_m"], "m", f"factor {ORDER_OF_MAGNITUDE:.3g}",
                  paper.ERROR_MOTION_M / ORDER_OF_MAGNITUDE <= s["max_abs_error_motion_m"]
                  <= paper.ERROR_MOTION_M * ORDER_OF_MAGNITUDE),
        ]
    worst_pp = max(tr_1["static_pp_m"], tr_2["static_pp_m"])
    reduction = 1.0 - 0.5 * worst_pp / sim["open_loop_half_range_m"]
    sim["disturbance_reduction"] = reduction
    s10_1, s10_2 = tr_1["settling_10nm_s"], tr_2["settling_10nm_s"]
    paper_s10_2 = table2["tr2"]["settling_10nm_s"]
    checks += [
        Check("disturbance_reduction", "disturbance reduction vs the open-loop x_f (same rig and seed)",
              paper.DISTURBANCE_REDUCTION, reduction, "-",
              f">= {quantity(DISTURBANCE_REDUCTION_MIN, 'percent')} (98 % to the percent)",
              reduction >= DISTURBANCE_REDUCTION_MIN, kind="percent"),
        Check("table2", "Table 2: Tr2 in +-30 nm on arrival (settling)", table2["tr2"]["settling_30nm_s"],
              tr_2["settling_30nm_s"], "s", "0 ms", tr_2["settling_30nm_s"] == 0.0),
        Check("table2", "Table 2: Tr1 +-10 nm settling much longer than Tr2's",
              table2["tr1"]["settling_10nm_s"], s10_1, "s",
              f">= {MUCH_LONGER_FACTOR:g} x and >= {quantity(MUCH_LONGER_S, 'time')} more than Tr2's",
              s10_1 >= MUCH_LONGER_FACTOR * s10_2 and s10_1 - s10_2 >= MUCH_LONGER_S,
              note=f"Tr2 settles to +-10 nm in {quantity(s10_2, 'time')} "
                   f"(paper {quantity(paper_s10_2, 'time')})"),
        Check("table2", "Fig. 16: Tr1 PSD above 100 Hz higher than Tr2's (ratio)", "> 1",
              tr_1["psd_power_above_100hz_m2"] / tr_2["psd_power_above_100hz_m2"], "-", "> 1",
              tr_1["psd_power_above_100hz_m2"] > tr_2["psd_power_above_100hz_m2"],
              note="at rest both errors are the interferometer's quantisation"),
    ]
    return checks


def _table2_text(sim: dict) -> str:
    rows = ["Table 2 (paper | simulated), ms:"]
    for key in ("settling_30nm_s", "positioning_30nm_s", "settling_10nm_s", "positioning_10nm_s"):
        cells = [f"{n} {paper.TABLE2[n][key] * 1e3:.0f} | {sim[n][key] * 1e3:.1f}" for n in TRAJECTORIES]
        rows.append(f"  {key}: " + ";  ".join(cells))
    return "\n".join(rows)


def _fig14(ctx: RunContext, runs: dict[str, LoopResult], trajs: dict[str, Trajectory]) -> None:
    """Fig. 14 as the paper lays it out: Tr1 left, Tr2 right (a move file's run, if any, a third
    column); (a)(b) r, (c)(d) r - x_f, (e)-(h) r - x_f magnified (Table 2's bands; the static
    precision), (i)(j) x_f - x_c on the stroke, (k)(l) u_c."""
    fig, axes = plt.subplots(6, len(trajs), figsize=(5.5 * len(trajs), 13), sharex=True, squeeze=False)
    letters = "abcdefghijkl"  # the paper's panels (two columns); a move file's column has none
    for col, name in enumerate(trajs):
        res, traj = runs[name], trajs[name]
        t, style = res.t, {"tr1": "b-", "tr2": "r-"}.get(name, "g-")
        plot_signal(axes[0, col], t, res["r"], "position", "r", "k-")
        plot_signal(axes[1, col], t, res["e"], "error", "r - x_f", style, lw=0.5)
        plot_signal(axes[2, col], t, res["e"], "error", "r - x_f", style, lw=0.5,
                    range_m=FIG14_ERROR_RANGE_M, bands_m=tuple(BANDS_M.values()))
        plot_signal(axes[3, col], t, res["e"], "error", "r - x_f", style, lw=0.5,
                    range_m=FIG14_STATIC_RANGE_M)
        plot_signal(axes[4, col], t, res["rel"], "relative", "x_f - x_c", style, lw=0.5,
                    range_m=STROKE_RANGE_M, clip=False)
        plot_signal(axes[5, col], t, res["u_c"], "voltage", "u_c", style, lw=0.5)
        for row in range(6):
            axes[row, col].set_title(f"({letters[2 * row + col]}) {traj.name}" if col < 2 else traj.name,
                                     fontsize=8)
        set_time_axis(axes[5, col])
    extra = ", move file" if len(trajs) > 2 else ""
    fig.suptitle(f"Fig. 14: fast positioning, Tr1 (left) and Tr2 (right){extra}")
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig14_fast_positioning.png", dpi=100)
    plt.close(fig)


def _fig15(ctx: RunContext, runs: dict[str, LoopResult], trajs: dict[str, Trajectory]) -> None:
    fig, axes = plt.subplots(3, len(trajs), figsize=(5.5 * len(trajs), 8), sharex=True)
    letters = "abcdef"
    for col, name in enumerate(trajs):
        res = runs[name]
        err = res["xhat_c"] - res["x_c"]
        top = axes[0, col]
        plot_signal(top, res.t, res["x_c"], "position", "position", "k-", label="x_c (interferometer)")
        plot_signal(top, res.t, res["xhat_c"], "position", "position", "b--", label="xhat_c (Kalman)")
        axes[0, col].legend(fontsize=7)
        plot_signal(axes[1, col], res.t, err, "relative", "xhat_c - x_c", "b-", lw=0.5)
        plot_signal(axes[2, col], res.t, err, "relative", "xhat_c - x_c", "b-", lw=0.5,
                    range_m=FIG15_ESTIMATE_RANGE_M)
        set_time_axis(axes[2, col])
        for row in range(3):
            axes[row, col].set_title(f"({letters[2 * row + col]}) {trajs[name].name}" if col < 2
                                     else trajs[name].name, fontsize=8)
    fig.suptitle("Fig. 15: Kalman estimate of the coarse position")
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig15_kalman_estimate.png", dpi=100)
    plt.close(fig)


def _fig16(ctx: RunContext, psds: dict[str, tuple[np.ndarray, np.ndarray] | None]) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"tr1": ("b-", "Tr1 (linear acceleration)"), "tr2": ("r--", "Tr2 (minimum jerk)")}
    for name, p in psds.items():
        if p is not None:
            style, label = styles.get(name, ("g-.", "move file"))
            plot_psd(ax, p[0][1:], p[1][1:], "error", "PSD of r - x_f", style, label=label)
    ax.axvline(HIGH_BAND_HZ, color="k", ls=":", lw=0.8)
    ax.set_title(f"Fig. 16: PSD of r - x_f, {PSD_WINDOW_S[0]:g}-{PSD_WINDOW_S[1]:g} s")
    if any(p is not None for p in psds.values()):
        ax.legend()
    else:
        ax.text(0.5, 0.5, "record too short for the PSD window", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(ctx.figures / "fig16_error_psd.png", dpi=110)
    plt.close(fig)

