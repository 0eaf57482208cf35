"""The figures of the repeated-move studies (experiments.repeat, experiments.learn), in the units
people read (r - x_f in nm, x_f - x_c in um, inputs in V, time in ms from the move's start).

    repeat_figure(path, t, traj, arrays)              # mean +- spread per signal over the trials
    learn_figure(path, trials, t, traj, e_first, e_best, best)  # the error trial by trial
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from dsa_mj.units import axis_scale
from experiments.plotting import plot_signal

#: the window shown around the move, s: from before its start to after its end (the settle)
BEFORE_S, AFTER_S = 0.02, 0.05
#: r - x_f's bands, m (Table 2's +-30 and +-10 nm)
ERROR_BANDS_M = (30e-9, 10e-9)
#: the recorded signals' names as the paper writes them
LABELS = {"e": "r - x_f", "rel": "x_f - x_c"}


def _window(t: np.ndarray, traj) -> tuple[np.ndarray, np.ndarray]:
    """(mask, time in ms from the move's start) of the shown window."""
    mask = (t >= traj.t0_s - BEFORE_S) & (t <= traj.t_end_s + AFTER_S)
    return mask, (t[mask] - traj.t0_s) * 1e3


def repeat_figure(path: Path, t: np.ndarray, traj, arrays: dict[str, np.ndarray],
                  signals: dict[str, str], trials: int) -> None:
    """One panel per signal: the repeatable part (the mean over the trials) and +-2 x the random
    part (their spread) around it, over the move and its settle."""
    mask, ms = _window(t, traj)
    fig, axes = plt.subplots(len(signals), 1, figsize=(9, 2.2 * len(signals)), sharex=True)
    for ax, (name, kind) in zip(np.atleast_1d(axes), signals.items(), strict=True):
        mean, spread = arrays[f"{name}_mean"][mask], arrays[f"{name}_spread"][mask]
        scale, _ = axis_scale(kind)
        ax.fill_between(ms, (mean - 2 * spread) * scale, (mean + 2 * spread) * scale, color="tab:orange",
                        alpha=0.4, lw=0, label="+-2 x random part (spread)")
        plot_signal(ax, ms, mean, kind, LABELS.get(name, name), "b-", lw=0.8, label="repeatable part (mean)",
                    bands_m=ERROR_BANDS_M if name == "e" else ())
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].set_title(f"{traj.name} x {trials} trials: what repeats and what does not", fontsize=9)
    axes[-1].set_xlabel("time from the move's start [ms]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def learn_figure(path: Path, trials: list[dict], t: np.ndarray, traj, e_first: np.ndarray,
                 e_best: np.ndarray, best: int) -> None:
    """Left: the max |r - x_f| in motion and the rms error over the record, trial by trial (log
    axis). Right: r - x_f of trial 0 and of the best trial over the move and its settle."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    scale, unit = axis_scale("error")
    j = [x["trial"] for x in trials]
    a.semilogy(j, [x["max_abs_error_motion_m"] * scale for x in trials], "bo-",
               label="max |r - x_f| in motion")
    a.semilogy(j, [x["rms_error_m"] * scale for x in trials], "gs-", label="rms r - x_f over the record")
    a.set_xlabel("trial")
    a.xaxis.set_major_locator(MaxNLocator(integer=True))
    a.set_ylabel(f"error [{unit}]")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7)
    a.set_title(f"learning {traj.name}", fontsize=9)
    mask, ms = _window(t, traj)
    plot_signal(b, ms, e_first[mask], "error", "r - x_f", "r-", lw=0.7, label="trial 0")
    plot_signal(b, ms, e_best[mask], "error", "r - x_f", "b-", lw=0.8, label=f"trial {best} (best)",
                bands_m=ERROR_BANDS_M)
    b.set_xlabel("time from the move's start [ms]")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
