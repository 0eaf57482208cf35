"""Iterative learning control of a repeated move: the learning filter, its convergence condition and
the update from trial to trial (no rig, no loop: arrays in, arrays out).

The law (frequency-domain, Q-filtered, regularised model inverse; D. A. Bristow, M. Tharayil,
A. G. Alleyne, "A survey of iterative learning control", IEEE Control Systems Magazine 26(3),
2006, Sec. "Design", eqs. (7), (14) and the frequency-domain convergence condition (13)):

    f_{j+1} = Q (f_j - L e_j)                                             (ILC update)

f = (f_f, f_c) the feedforward on u_f and u_c (V, dsa_mj/loop/feedforward.py), e = r - x_f the
error as measured, over one trial of N ticks. In the frequency domain, on an FFT of N + W points
(zero padding: the learning filter is non-causal, it may use e at later ticks, which is what a
whole recorded trial allows), per frequency w

    L(w) = gamma R^-1 J^H / (J R^-1 J^H + 1)                              (norm-optimal step)
    Q(w) = (1 - leak) / (1 + (f / f_Q)^(2 q))                              (zero-phase low-pass)

J(w) = (J_f, J_c) the response of e to the feedforward on u_f and u_c (m/V), measured on the model
(dsa_mj/learn/model.py: impulses along the move); gamma the learning gain. L is the minimiser of
|e_{j+1}|^2 + df^H R df for the step df (the norm-optimal ILC of N. Amann, D. H. Owens, E. Rogers,
"Iterative learning control for discrete-time systems with exponential rate of convergence", IEE
Proc. Control Theory Appl. 143(2), 1996, per frequency) with R = diag(r_f, r_c), r_k =
(REGULARISATION x max|J_k|)^2: each input's effort is weighed by what it can do, so the table puts
its work where it is effective (u_c below ~20 Hz, where the carriage's cogging and friction act;
u_f above) and stays bounded where J vanishes (at 0 Hz both loops integrate, so the integrators,
not the table, hold the error there). Q, a Butterworth magnitude squared (filtfilt's), bounds what
is learned to where the model is trusted; its gain 1 - leak below 1 (``LEAKAGE``, a forgetting
factor) makes the table forget, trial by trial, what the error does not ask for: where the model
says a table moves e and the rig does not (the carriage held by static friction at rest: the
frictionless model's J_c is not the stuck carriage's 0), errors the table cannot remove would
otherwise pile up in it without end (measured: u_c's table growing over 20 trials and the rms error
with it, 1.6 -> 6.6 nm, on the emulated rig). It costs a residual of leak / (leak + gamma) of the
repeatable error where the law acts. On the model itself the error shrinks per trial and
frequency by 1 - gamma s / (s + 1), s = J R^-1 J^H: by about 1 - gamma where s >> 1.

Convergence (checked before the first trial, :func:`design`): the trial-to-trial map of the error
is T(w) = Q(w) (1 - J(w) L(w)) (the table moves only along L, so the map of e is scalar); the
iteration converges monotonically if |T| < 1 at every frequency (Bristow et al.'s (13); at 0 Hz
J = 0, nothing is learned and |T| = 1 - leak). It is checked on the mean response at every
frequency, and against every single impulse response too above the frequency a single response
resolves (1 / its window: 10 Hz; the loop is not time-invariant along a move, the sliding mode
changes with the speed, and their spread is the margin); where it fails, f_Q is lowered until it
holds. Below that frequency a single 0.1 s response is no estimate of the response: reported
(``rho_each_slow``), not checked. Trial-varying noise w_j in e_j passes to the table as Q L w_j each
trial and decays with T: bounded, it cannot make a converging iteration diverge; where the law acts
(J L = a) it adds to each trial's mean square error q^2 a^2 / (1 - q^2 (1 - a)^2) of the noise's
(q = 1 - leak; gamma / (2 - gamma) without leakage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft

#: the inputs, in the order of the feedforward's rows and the responses' index k
CHANNELS = ("u_f", "u_c")
#: sqrt(r_k) as a fraction of the peak gain max|J_k| of feedforward k: the law acts where |J_k| is
#: above about this fraction of its peak (60 dB)
REGULARISATION = 1e-3
#: the |T| the convergence check allows at any frequency (at 0 Hz J = 0: L = 0, T = Q = 1 - leak, the
#: table forgets there and the loops' integrators hold the error)
RHO_MAX = 1.0
#: the Q filter's loss per trial (its gain 1 - LEAKAGE at 0 Hz): the table forgets what no error asks for
LEAKAGE = 0.05
#: the Q filter's order q (a Butterworth of order q, applied forward and backward)
Q_ORDER = 2
#: each step down of f_Q when the convergence check fails, and the lowest f_Q tried, Hz
Q_STEP, Q_MIN_HZ = 2 ** 0.25, 20.0


class LearningDesignError(ValueError):
    """No learning filter meets the convergence condition (one line: why)."""


@dataclass(frozen=True)
class Responses:
    """The model's response of the errors to the feedforward, from impulses along the move.

    fs_hz: the sampling rate. h: (impulses, 2, W) the response over W ticks of e = r - x_f to an
    impulse of 1 V in feedforward k (h[m, k], m/V; k: u_f, u_c), one per impulse m.
    """

    fs_hz: float
    h: np.ndarray

    @property
    def window(self) -> int:
        return int(self.h.shape[-1])

    @property
    def mean(self) -> np.ndarray:
        """(2, W): the mean impulse response, what L is designed from."""
        return self.h.mean(axis=0)


@dataclass(frozen=True)
class LearningFilter:
    """L and Q on the FFT grid of one trial length (:func:`design` makes it; :meth:`update` uses it).

    n_ticks: the trial's ticks; n_fft: the FFT's length (>= n_ticks + W); gain: gamma; q_cutoff_hz:
    f_Q; L: (2, bins) complex, V/m; Q: (bins,) real in [0, 1];
    rho_max: the largest |T| checked (the mean response everywhere, every single
    one above the frequency it resolves), at rho_at_hz; q_tried_hz: the f_Q tried before, highest
    first (empty: the first held); rho_each_slow: the largest over the single responses below that
    frequency (reported, not checked).
    """

    fs_hz: float
    n_ticks: int
    n_fft: int
    gain: float
    q_cutoff_hz: float
    L: np.ndarray
    Q: np.ndarray
    rho_max: float
    rho_at_hz: float
    q_tried_hz: tuple[float, ...] = ()
    rho_each_slow: float = 0.0

    def update(self, f: np.ndarray, e: np.ndarray, start: int = 0, lead: int = 0) -> np.ndarray:
        """f_{j+1} = Q (f_j - L e_j): f (2, n_ticks) V, the table trial j ran with (rows u_f, u_c);
        e (n_ticks,) m, its error r - x_f, learned from ``lead`` ticks before tick ``start`` on (the
        learning's window: from just before the move's start); the step on u_f acts from ``lead``
        ticks before that on, the step on u_c from ``lead`` ticks before ``start``, each rising as a
        raised cosine over those ticks (the non-causal L anticipates, within that lead; before the
        move the carriage is held by static friction: u_c's table starts with it); returns
        (2, n_ticks) V."""
        f, e = np.asarray(f, dtype=float), np.asarray(e, dtype=float)
        if f.shape != (2, self.n_ticks) or e.shape != (self.n_ticks,):
            raise ValueError(f"f must be (2, {self.n_ticks}) and e ({self.n_ticks},), "
                             f"got {f.shape} and {e.shape}")
        if not np.isfinite(e).all():
            raise ValueError("the trial's errors hold a non-finite value: nothing can be learned from it")
        e = e.copy()
        e[:max(0, start - lead)] = 0.0
        step = fft.irfft(-self.L * fft.rfft(e, self.n_fft), self.n_fft, axis=1)[:, :self.n_ticks]
        step[0] *= window(self.n_ticks, max(0, start - lead), lead)
        step[1] *= window(self.n_ticks, start, lead)
        out = fft.irfft(self.Q * fft.rfft(f + step, self.n_fft, axis=1), self.n_fft, axis=1)[:, :self.n_ticks]
        return np.ascontiguousarray(out)

    def as_dict(self) -> dict:
        """What result.json says of the filter (SI units)."""
        return {"law": "f_{j+1} = Q (f_j - L e_j), L = gamma R^-1 J^H / (J R^-1 J^H + 1) (norm-optimal, "
                       "Amann, Owens, Rogers 1996; Q-filtered, Bristow, Tharayil, Alleyne 2006)",
                "gain": self.gain, "q_cutoff_hz": self.q_cutoff_hz, "q_order": Q_ORDER,
                "q_cutoff_tried_hz": list(self.q_tried_hz), "regularisation": REGULARISATION,
                "leakage": LEAKAGE,
                "convergence": {"condition": f"|Q (1 - J L)| < {RHO_MAX:g} above 0 Hz: "
                                             "for the model's mean response everywhere, for each of its "
                                             "impulse responses above the frequency one resolves",
                                "rho_max": self.rho_max, "at_hz": self.rho_at_hz,
                                "rho_each_where_slow": self.rho_each_slow},
                "fft_length": self.n_fft}


def window(n_ticks: int, start: int, lead: int) -> np.ndarray:
    """(n_ticks,): 0 before ``start - lead``, a raised cosine up to 1 at ``start``, 1 after."""
    w = np.ones(n_ticks)
    a = max(0, start - lead)
    w[:a] = 0.0
    if start > a:
        w[a:start] = 0.5 - 0.5 * np.cos(np.pi * (np.arange(start - a) + 0.5) / (start - a))
    return w


def q_filter(freqs_hz: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """Q(f) = (1 - LEAKAGE) / (1 + (f / f_Q)^(2 q)): a Butterworth of order q forward and backward (zero
    phase), with the forgetting factor."""
    return (1.0 - LEAKAGE) / (1.0 + (np.asarray(freqs_hz) / cutoff_hz) ** (2 * Q_ORDER))


def learning_gains(J: np.ndarray, gain: float) -> np.ndarray:
    """L = gamma R^-1 J^H / (J R^-1 J^H + 1) per bin for J (2, bins): (2, bins), V/m."""
    r = np.empty(2)
    for k in range(2):
        peak = np.abs(J[k]).max()
        if not peak > 0:
            raise LearningDesignError(f"r - x_f does not respond to a feedforward on {CHANNELS[k]} on the "
                                      "model: nothing to learn with")
        r[k] = (REGULARISATION * peak) ** 2
    s = (np.abs(J) ** 2 / r[:, None]).sum(axis=0)
    return gain * np.conj(J) / r[:, None] / (s + 1.0)


def error_map(Q: np.ndarray, L: np.ndarray, J: np.ndarray) -> np.ndarray:
    """|T| = |Q (1 - J L)| per bin (bins,): how much of trial j's error is left in trial j + 1."""
    return np.abs(Q * (1.0 - (J * L).sum(axis=0)))


def design(responses: Responses, n_ticks: int, gain: float = 0.5,
           q_cutoff_hz: float = 1000.0) -> LearningFilter:
    """The learning filter for trials of ``n_ticks`` from the model's ``responses``: L from their
    mean, Q at ``q_cutoff_hz`` lowered (by ``Q_STEP``) until the convergence condition holds for
    every single response; LearningDesignError if none down to ``Q_MIN_HZ`` does, or for a gain
    outside (0, 1]."""
    if not (0 < gain <= 1):
        raise LearningDesignError(f"the learning gain must be in (0, 1], got {gain!r}")
    if not (q_cutoff_hz > 0 and math.isfinite(q_cutoff_hz)):
        raise LearningDesignError(f"the Q filter's cutoff must be a positive frequency, "
                                  f"got {q_cutoff_hz!r} Hz")
    n_fft = fft.next_fast_len(n_ticks + responses.window, real=True)
    freqs = np.fft.rfftfreq(n_fft, 1.0 / responses.fs_hz)
    J_mean = fft.rfft(responses.mean, n_fft, axis=-1)
    J_each = fft.rfft(responses.h, n_fft, axis=-1)
    resolution = responses.fs_hz / responses.window
    L = learning_gains(J_mean, gain)
    tried: list[float] = []
    f_q = q_cutoff_hz
    while f_q >= Q_MIN_HZ:
        Q = q_filter(freqs, f_q)
        nominal = error_map(Q, L, J_mean)
        resolved = freqs >= resolution  # where a single response says something of the response
        each = np.max([error_map(Q, L, Jm) for Jm in J_each], axis=0)
        rho = np.where(resolved, np.maximum(nominal, each), nominal)
        worst = 1 + int(np.argmax(rho[1:]))  # above 0 Hz
        if rho[worst] < RHO_MAX:
            slow = ~resolved
            slow[0] = False
            return LearningFilter(fs_hz=responses.fs_hz, n_ticks=n_ticks, n_fft=n_fft, gain=gain,
                                  q_cutoff_hz=f_q, L=L, Q=Q,
                                  rho_max=float(rho[worst]), rho_at_hz=float(freqs[worst]),
                                  q_tried_hz=tuple(tried),
                                  rho_each_slow=float(each[slow].max()) if slow.any() else 0.0)
        tried.append(f_q)
        f_q /= Q_STEP
    raise LearningDesignError(f"no Q filter from {q_cutoff_hz:g} Hz down to {Q_MIN_HZ:g} Hz makes the "
                              "learning "
                              f"converge on the model's impulse responses (|T| = "
                              f"{rho[worst]:.3g} at {freqs[worst]:.0f} Hz with f_Q = {tried[-1]:.0f} Hz)")
