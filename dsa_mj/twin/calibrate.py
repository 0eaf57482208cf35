"""The digital twin's parameters from an identification (docs/design.md §9): RigParams fitted to what
the measurements determine, the prior everywhere else, and a TOML that says which is which.

:func:`calibrate` maps an :class:`dsa_mj.identification.sequence.Identification` to a
:class:`Calibration`: the calibrated ``params`` (a RigParams), the ``estimates``
{TOML path: {estimate, std, prior, unit}} of everything identified, and ``kept`` {TOML path:
reason} for every parameter left at its prior. ``Calibration.to_toml()`` writes a file that
``RigParams.from_toml`` (and every ``--config``) reads, each key commented "identified" or "prior";
an identified key whose fit failed an adequacy check (dsa_mj/identification/adequacy.py) is
commented "identified; model inadequate: why" (``inadequate`` {TOML path: why}).

What moves and why:

* fine.k_N_per_m, c_N_s_per_m, K_af_N_per_V: the closed-loop u_f -> x_f fit (m_f given, Sec. 3.1).
  A user-supplied m_f other than the prior's goes to fine.m_lens_kg (the appendage of the ~6 kHz
  mode is kept).
* coarse.K_ac_N_per_V: the sliding u_c -> x_c fit (m_c given); a user-supplied m_c goes to
  coarse.m_carriage_kg. coarse.k_presliding_N_per_m, c_presliding_N_s_per_m: the at-rest FRF.
* frame.m_kg, k_N_per_m, c_N_s_per_m: the ~240 Hz mode of the sliding FRF is the frame's
  (models/dsa.xml: the frame carries the heads and the motor stator, on its support to the floor).
  Its pole gives frame.mode_hz = sqrt(k/M) and frame.zeta = c / (2 sqrt(k M)); the antiresonance below
  it the modal mass M (m_c / M = (f_pole / f_anti)^2 - 1). All three are moved, M first, then
  k = M w^2 and c = 2 zeta M w, so the twin has the measured frequency, damping and mass ratio. If
  M is not determined (its standard error above ``FRAME_MASS_MAX_REL``), the prior's mass is kept
  and only k and c move: frequency and damping are still right, the antiresonance is not.
* floor.rms_m, mode_hz, zeta: the 0 V records' PSD fit; sensor.noise_std_m: their high band.
* friction.mean_N, std_N, min_N, max_N: the statistics of the friction map along the rail (sliding
  friction; standard errors from the map's effective number of independent samples). The measured
  profile itself goes to friction_map.npz (``Calibration.write``), which the TOML's
  ``[friction] map_file`` names: the twin rides on it, the end values holding beyond the measured
  stretch; without the file a twin builds a seeded random field with the statistics
  (dsa_mj/sim/friction.py). If the four do not make a bounded (Beta) law, min and max are widened a
  little (say so) or, failing that, the prior's are kept. friction.coulomb_ratio: moved only if the
  breakaway starts exceed the sliding friction significantly (> 10 % and > 3 standard errors:
  ``STRIBECK_MIN_EXCESS``).
* friction.g_rms_N (result.json and the summary only, not a parameter): the rms of g(x), the force
  along the rail that does not change sign with the direction (half the sum of the forces out and
  back: cogging, the rail's tilt, a cable; dsa_mj/identification/friction.py), which the friction
  statistics leave out. friction.max_N is d_c_max of (26): the sliding mode's switching gain follows
  it (``dsa-mj calibrate``'s summary says by how much).

This module never imports mujoco.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dsa_mj.identification.sequence import Identification
from dsa_mj.measure.fit import Estimate
from dsa_mj.params import RigParams
from dsa_mj.runtime.dotted import flatten, unflatten
from dsa_mj.runtime.files import atomic_write_text
from dsa_mj.runtime.toml_files import toml_text
from dsa_mj.sim.friction import beta_law, save_friction_map

#: above this relative standard error the frame's modal mass is not trusted (prior kept)
FRAME_MASS_MAX_REL = 0.2
#: a breakaway / sliding ratio above 1 + this, and 3 standard errors, moves friction.coulomb_ratio.
#: On a pure-Coulomb rig the starts read the breakaway up to ~6 % above the push test and the sliding
#: friction (tests/test_identification.py; 1.025-1.054 seen with 4-8 starts): a smaller excess is the
#: method's own bias, not a Stribeck drop
STRIBECK_MIN_EXCESS = 0.10

#: why a parameter is never identified here (TOML path -> reason)
NOT_IDENTIFIED = {
    "fs_hz": "the rig's sample rate (given)",
    "substeps": "the simulation's physics steps per tick",
    "fine.m_appendage_kg": "part of m_f (given); sets the ~6 kHz second mode, above the fitted band",
    "fine.k_flex_N_per_m": "the ~6 kHz second mode lies above the fitted band (<= 2 kHz)",
    "fine.c_flex_N_s_per_m": "the ~6 kHz second mode lies above the fitted band (<= 2 kHz)",
    "fine.tau_coil_s": "the coil's L/R from its data (Sec. 2); held in the FRF model, not fitted",
    "fine.stroke_m": "a hardware limit",
    "fine.u_max_V": "a hardware limit",
    "coarse.m_bristle_kg": "the rolling elements' mass, a device of the twin's friction model",
    "coarse.F_max_N": "a hardware limit",
    "coarse.u_max_V": "a hardware limit",
    "coarse.cogging_N": "not separated from other direction-independent forces along the rail "
                        "(their rms is reported as friction.g_rms_N)",
    "coarse.cogging_pitch_m": "cogging not identified",
    "friction.rail_min_m": "the twin's map is a seeded random field with the measured statistics",
    "friction.rail_max_m": "the twin's map is a seeded random field with the measured statistics",
    "friction.knots": "the twin's map is a seeded random field with the measured statistics",
    "friction.correlation_m": "the map's correlation length is not fitted",
    "friction.map_file": "no measured map written (Calibration.write writes one)",
    "friction.stribeck_velocity_m_per_s": "the Stribeck speed is not resolved by the starts",
    "floor.highpass_hz": "below what a seconds-long record shows through the 39 Hz suspension",
    "sensor.resolution_m": "the interferometer's specification",
    "sensor.v_max_m_per_s": "the interferometer's specification",
    "dac.bits": "the DAC's specification",
    "dac.range_V": "the DAC's specification",
    "disturbance.file": "set by the twin check (dsa_mj/twin/check.py), not by calibration",
    "disturbance.scale": "set by the twin check (dsa_mj/twin/check.py), not by calibration",
}


@dataclass
class Calibration:
    """The calibrated RigParams, what was identified (``estimates``), what kept its prior (``kept``) and
    which estimates come from a fit the model does not explain (``inadequate``: path -> why)."""

    params: RigParams
    prior: RigParams
    estimates: dict[str, dict[str, Any]] = field(default_factory=dict)
    kept: dict[str, str] = field(default_factory=dict)
    inadequate: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    friction_map: tuple[np.ndarray, np.ndarray] | None = None  #: measured (x_m, breakaway N), for map_file

    def write(self, folder: str | Path, header: str = "", name: str = "calibrated.toml") -> Path:
        """Write ``folder/name`` and, with a measured friction map, ``folder/friction_map.npz`` (named
        by ``[friction] map_file``, so the twin rides on the rig's own friction profile; ``params``
        then names it too). Returns the TOML's path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        if self.friction_map is not None:
            path = save_friction_map(folder / "friction_map.npz", *self.friction_map,
                                     "breakaway friction along the rail measured by dsa-mj's identification")
            friction = replace(self.params.friction, map_file=str(path.resolve()))
            self.params = replace(self.params, friction=friction)
            self.kept.pop("friction.map_file", None)
        return atomic_write_text(folder / name, self.to_toml(header, relative_to=folder))

    def to_toml(self, header: str = "", relative_to: str | Path | None = None) -> str:
        """TOML text ``RigParams.from_toml`` reads back to ``params``; every key's comment says where its
        value comes from ("identified: estimate +- std unit", "identified; model inadequate: why;
        estimate +- std unit" or "prior: why").

        relative_to: the folder the file will sit in; file names under it are written relative."""
        base = Path(relative_to).resolve() if relative_to is not None else None
        lines = header.splitlines() if header else []
        lines += ["dsa-mj calibration: 'identified' lines come from the identification (estimate +- std),",
                  "'prior' lines keep the prior's value (the reason follows); 'model inadequate': the fit",
                  "that gave the value failed its adequacy check (the model does not explain the data)."]
        lines += [f"note: {n}" for n in self.notes]
        values = flatten(self.params.to_dict())
        comments = {}
        for name, value in values.items():
            if isinstance(value, str) and value and base is not None and Path(value).is_relative_to(base):
                values[name] = str(Path(value).relative_to(base))
            if name == "friction.map_file" and value:
                comments[name] = self._identified(name, "the friction measured along the rail "
                                                        "(breakaway = sliding / coulomb_ratio)")
            elif name in self.estimates:
                e = self.estimates[name]
                comments[name] = self._identified(name, f"{e['estimate']:.6g} +- {e['std']:.2g} {e['unit']}")
            else:
                comments[name] = f"prior: {self.kept.get(name, 'not identified')}"
        return toml_text(unflatten(values), comments, header="\n".join(lines))

    def _identified(self, path: str, what: str) -> str:
        """An identified key's comment: "identified: what", or with the failed check's clause."""
        why = self.inadequate.get(path)
        return f"identified; model inadequate: {why}; {what}" if why else f"identified: {what}"

    def summary_rows(self) -> list[tuple[str, str, str, str]]:
        """(path, estimate +- std, prior, unit) for a table."""
        return [(k, f"{v['estimate']:.5g} +- {v['std']:.2g}", f"{v['prior']:.5g}", v["unit"])
                for k, v in self.estimates.items()]


def _set(params: RigParams, changes: dict[str, float]) -> RigParams:
    return params.updated(unflatten(changes), source="calibration")


def calibrate(ident: Identification) -> Calibration:
    """Fit RigParams to ``ident`` (see the module docstring)."""
    prior = ident.prior
    cal = Calibration(params=prior, prior=prior)
    changes: dict[str, float] = {}

    def put(path: str, est: Estimate, toml: bool = True) -> None:
        cal.estimates[path] = {**est.to_dict(), "prior": float(_get_prior(prior, path))}
        if toml:
            changes[path] = est.value

    if ident.m_f_kg != prior.fine.m_f_kg:
        changes["fine.m_lens_kg"] = ident.m_f_kg - prior.fine.m_appendage_kg
        cal.notes.append(f"m_f = {ident.m_f_kg:g} kg as supplied: fine.m_lens_kg = m_f - the prior's "
                         "appendage")
    if ident.m_c_kg != prior.coarse.m_c_kg:
        changes["coarse.m_carriage_kg"] = ident.m_c_kg - prior.coarse.m_bristle_kg
        cal.notes.append(f"m_c = {ident.m_c_kg:g} kg as supplied: coarse.m_carriage_kg = m_c - the rolling "
                         "elements")
    if ident.fine is not None:
        put("fine.k_N_per_m", ident.fine.k)
        put("fine.c_N_s_per_m", ident.fine.c)
        put("fine.K_af_N_per_V", ident.fine.K_af)
    if ident.coarse is not None:
        _coarse(ident, put, changes, cal)
    if ident.floor is not None:
        fl = ident.floor
        put("floor.rms_m", fl.rms)
        put("floor.mode_hz", fl.mode_hz)
        put("floor.zeta", fl.zeta)
        put("sensor.noise_std_m", fl.noise_std)
    if ident.friction is not None:
        _friction(ident, put, changes, cal)
    cal.params = _set(prior, changes)
    cal.inadequate = inadequate_parameters(ident)
    reasons = _missing_reasons(ident)
    for path in flatten(prior.to_dict()):
        if path not in changes:
            cal.kept[path] = reasons.get(path) or NOT_IDENTIFIED.get(path) or "not identified"
    return cal


def inadequate_parameters(ident: Identification) -> dict[str, str]:
    """{TOML path: why} for each parameter a fit determined that failed an adequacy check (the
    checks' clauses joined by "; " when several failed)."""
    out: dict[str, list[str]] = {}
    for check in ident.failed_checks:
        for path in check.parameters:
            out.setdefault(path, []).append(check.why())
    return {path: "; ".join(why) for path, why in out.items()}


def _get_prior(prior: RigParams, path: str) -> float:
    if path == "frame.mode_hz":
        return prior.frame.mode_hz
    if path == "frame.zeta":
        return prior.frame.zeta
    return float(prior.value_at(path))


def _missing_reasons(ident: Identification) -> dict[str, str]:
    """Why each identifiable parameter kept its prior in this run (a step did not run or stopped)."""
    why = f"not measured: the sequence stopped ({ident.stopped})" if ident.stopped else "not measured"
    out: dict[str, str] = {}
    if ident.fine is None:
        out.update({p: why for p in ("fine.k_N_per_m", "fine.c_N_s_per_m", "fine.K_af_N_per_V")})
    if ident.coarse is None:
        out.update(dict.fromkeys(("coarse.K_ac_N_per_V", "frame.m_kg", "frame.k_N_per_m", "frame.c_N_s_per_m",
                                  "coarse.k_presliding_N_per_m", "coarse.c_presliding_N_s_per_m"), why))
    elif ident.coarse.rest is None:
        out.update({p: "the at-rest FRF was not measured (" + why + ")"
                    for p in ("coarse.k_presliding_N_per_m", "coarse.c_presliding_N_s_per_m")})
    if ident.floor is None:
        out.update({p: why for p in ("floor.rms_m", "floor.mode_hz", "floor.zeta", "sensor.noise_std_m")})
    if ident.friction is None:
        out.update(dict.fromkeys(("friction.mean_N", "friction.std_N", "friction.min_N", "friction.max_N"),
                                 why))
    out.setdefault("friction.coulomb_ratio", "breakaway starts not above the sliding friction (pure Coulomb)")
    out.setdefault("fine.m_lens_kg", "m_f is given (Sec. 3.1), the prior's")
    out.setdefault("coarse.m_carriage_kg", "m_c is given (Sec. 3.1), the prior's")
    return out


def _coarse(ident: Identification, put, changes: dict[str, float], cal: Calibration) -> None:
    co = ident.coarse
    put("coarse.K_ac_N_per_V", co.K_ac)
    if co.rest is not None:
        put("coarse.k_presliding_N_per_m", co.estimate("k_ps", "N/m"))
        put("coarse.c_presliding_N_s_per_m", co.estimate("c_ps", "N s/m"))
    f, z = co.mode_hz, co.zeta
    put("frame.mode_hz", f, toml=False)
    put("frame.zeta", z, toml=False)
    M = co.frame_mass
    if M.std <= FRAME_MASS_MAX_REL * M.value:
        put("frame.m_kg", M)
        mass = M.value
    else:
        mass = ident.prior.frame.m_kg
        cal.notes.append(f"frame modal mass not determined ({M.value:.3g} +- {M.std:.2g} kg): prior mass "
                         "kept, k and c moved to the measured frequency and damping")
    w = 2 * math.pi * f.value
    k = mass * w * w
    c = 2 * z.value * mass * w
    rel_k = math.hypot(2 * f.std / f.value, (M.std / M.value) if mass == M.value else 0.0)
    rel_c = math.hypot(z.std / z.value, f.std / f.value, (M.std / M.value) if mass == M.value else 0.0)
    put("frame.k_N_per_m", Estimate(k, k * rel_k, "N/m"))
    put("frame.c_N_s_per_m", Estimate(c, c * rel_c, "N s/m"))


def effective_samples(x: np.ndarray) -> float:
    """The number of independent samples in the correlated profile x (a map on a uniform grid):
    its size over the integral correlation length in grid steps, 1 + 2 sum rho_k up to rho's first
    zero (a 0.1 mm grid over a friction profile correlated over millimetres is not 900 samples)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    if n < 3 or not np.any(x):
        return float(max(1, n))
    acf = np.correlate(x, x, mode="full")[n - 1:] / (x @ x)
    first_zero = int(np.argmax(acf <= 0)) if np.any(acf <= 0) else n
    length = max(1.0, 1.0 + 2.0 * float(np.sum(acf[1:first_zero])))
    return n / length


def _friction(ident: Identification, put, changes: dict[str, float], cal: Calibration) -> None:
    fr = ident.friction
    n = effective_samples(fr.friction_N)
    sem = fr.std_N / math.sqrt(max(1, n))
    stats = {"mean_N": (fr.mean_N, sem), "std_N": (fr.std_N, fr.std_N / math.sqrt(2 * max(1, n - 1))),
             "min_N": (fr.min_N, fr.std_N / 4), "max_N": (fr.max_N, fr.std_N / 4)}
    p0 = ident.prior.friction
    lo, hi = fr.min_N, fr.max_N
    for widen in (0.0, 0.02, 0.05, 0.1):
        span = widen * (hi - lo)
        cand = replace(p0, mean_N=fr.mean_N, std_N=fr.std_N, min_N=lo - span, max_N=hi + span)
        try:
            beta_law(cand)
        except ValueError:
            continue
        if widen:
            cal.notes.append(f"friction min/max widened by {100 * widen:g} % of their span to make a "
                             "bounded law")
        for key, (_, s) in stats.items():
            put(f"friction.{key}", Estimate(float(getattr(cand, key)), float(s), "N"))
        break
    else:
        put("friction.mean_N", Estimate(fr.mean_N, sem, "N"))
        cal.notes.append("friction statistics make no bounded law: only the mean moved, std/min/max kept")
    g_rms = float(np.sqrt(np.mean(fr.g_N**2)))
    cal.estimates["friction.g_rms_N"] = {"estimate": g_rms, "std": float("nan"), "prior": 0.0, "unit": "N"}
    ok = np.isfinite(fr.breakaway_N) & (fr.sliding_at_starts_N > 0)
    if np.count_nonzero(ok) >= 2:
        ratio = fr.breakaway_N[ok] / fr.sliding_at_starts_N[ok]
        m, s = float(ratio.mean()), float(ratio.std(ddof=1) / math.sqrt(ratio.size))
        cal.estimates["friction.breakaway_to_sliding"] = {"estimate": m, "std": s, "prior": 1.0, "unit": "-"}
        if m > 1 + STRIBECK_MIN_EXCESS and m - 1 > 3 * s:
            put("friction.coulomb_ratio", Estimate(1.0 / m, s / m**2, "-"))
    # the measured profile itself, as breakaway forces (the plant's map; sliding = coulomb_ratio x it)
    ratio_cal = changes.get("friction.coulomb_ratio", ident.prior.friction.coulomb_ratio)
    cal.friction_map = (fr.x_m.copy(), fr.friction_N / ratio_cal)
