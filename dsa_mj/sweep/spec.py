"""A sweep's specification (TOML) and the tasks it stands for; everything validated before a run.

The file's keys, with an example (also what ``dsa-mj sweep --help`` prints): :data:`dsa_mj.sweep.SPEC_HELP`.

Keys are the TOML paths of ``--config`` (``RigParams.default().to_toml()`` lists them). A key with
``*``, ``?`` or ``[`` is a pattern over those paths (``friction.*_N``: min, max, mean and std of the
breakaway friction); it takes only ``scale``/``logscale`` (one factor for all its keys). A task's
column for a swept key holds the number drawn or listed: the absolute value, or for ``scale`` and
``logscale`` the factor. The draws of a key depend only on the seed and the key (numpy's
SeedSequence of both), not on the other keys, so adding a key leaves the others' draws as they were.

Unknown keys, values outside a parameter's allowed range (checked at every grid value and at both
ends of every random range, with RigParams' own validation), unknown experiments, studies
(``Experiment.study``: fastest_move), more than :data:`MAX_TASKS` tasks (10 000; counted before any
is planned), a spec file larger than 1 MiB, binary or a folder, and malformed entries raise
:class:`dsa_mj.params.ConfigError` naming the key and the allowed range.

``dsa-mj sweep SPEC --controller MODULE:NAME|FILE.py:NAME`` runs your controller in every task
(:func:`with_controller`; experiments/user_controller.py), with the ``[controller]`` table of the
spec's ``config`` as its parameters, the same in every task (they are not swept: sweep a parameter
of yours by running one sweep per value, each with its own config). The task ids then include the
controller, its parameters and its source's hash: results of another controller are never reused.

A value the controllers cannot be designed from (``design = "rig"``) is not refused here: whether
a design exists depends on the whole rig of a task (every swept key, the random draws), not on one
value set alone on the nominal rig, and finding out costs a full design per rig. Such a task
fails, and its row's ``error`` is the one line of :class:`dsa_mj.design.DesignError` naming the
parameters (e.g. "the controllers cannot be designed from fine.K_af_N_per_V = 1 N/V (nominal
0.0259 N/V): the fine loop ... is unstable"); the other tasks run, and where the design stops
existing is one of the sweep's results.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import itertools
import json
import math
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dsa_mj.params import ConfigError, RigParams, load_rig_config
from dsa_mj.runtime.dotted import flatten, unflatten
from dsa_mj.runtime.inputs import InputError, read_input
from dsa_mj.units import reading

TOP_LEVEL = ("experiment", "smoke", "seeds", "design", "record", "config", "grid", "random")
DESIGNS = ("nominal", "rig")
ABSOLUTE = ("uniform", "loguniform")
RELATIVE = ("scale", "logscale")
DISTRIBUTIONS = ABSOLUTE + RELATIVE
#: the most tasks (seeds x grid points) a spec may stand for: planning them takes ~1 ms each, running
#: them seconds each; more is refused before any is planned
MAX_TASKS = 10_000
#: the tables of a --config file ([fine], [coarse], ...): unquoted dotted keys arrive nested in them
GROUPS = tuple(f.name for f in dataclasses.fields(RigParams) if f.name not in ("fs_hz", "substeps"))


def known_experiments() -> tuple[str, ...]:
    """The experiments ``run_experiment`` accepts (the registry's names; no experiment imported)."""
    from experiments.registry import SUITE

    return SUITE.names()


def rig_paths(rig: RigParams) -> dict[str, dataclasses.Field]:
    """Every numeric rig parameter by its TOML path ("fs_hz", "fine.k_N_per_m", ...)."""
    out: dict[str, dataclasses.Field] = {}
    for f in dataclasses.fields(rig):
        value = getattr(rig, f.name)
        if dataclasses.is_dataclass(value):
            for g in dataclasses.fields(value):
                out[f"{f.name}.{g.name}"] = g
        else:
            out[f.name] = f
    return out


@dataclass(frozen=True)
class Axis:
    """One swept key: its spec name, the rig paths it sets, and its values or distribution.

    kind: "grid", or one of DISTRIBUTIONS; values: the grid's numbers, or (low, high);
    relative: the numbers are factors on the nominal value of each path.
    """

    key: str
    paths: tuple[str, ...]
    kind: str
    values: tuple[float, ...]
    relative: bool
    unit: str = ""  #: the SI unit of its paths' values (RigParams' field metadata)

    def show(self, number: float) -> str:
        """One of its numbers as people read it: "fine.k_N_per_m=46.0 N/m", "frame.m_kg=x1.10"
        (a factor on the nominal value)."""
        if self.relative:
            return f"{self.key}=x{number:.3g}"
        return f"{self.key}={reading(float(number), '' if self.unit == '-' else self.unit)}"

    def describe(self) -> str:
        """The spec entry in words, e.g. 'x[0.8, 1.2] uniform' or '[36, 48]'."""
        nums = ", ".join(f"{v:g}" for v in self.values)
        if self.kind == "grid":
            return f"{'x' if self.relative else ''}[{nums}] (grid)"
        law = "log-uniform" if self.kind.startswith("log") else "uniform"
        return f"{'x' if self.relative else ''}[{nums}] {law}"

    def draw(self, seed: int) -> float:
        """The random axis' number for ``seed`` (depends on the seed and the key only)."""
        rng = np.random.default_rng([seed, zlib.crc32(self.key.encode())])
        lo, hi = self.values
        if self.kind in ("loguniform", "logscale"):
            return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        return float(rng.uniform(lo, hi))

    def overrides(self, number: float, nominal: RigParams) -> dict[str, float]:
        """The rig values this axis sets for one of its numbers."""
        return {p: number * nominal.value_at(p) if self.relative else number for p in self.paths}


@dataclass(frozen=True)
class Task:
    """One experiment run of a sweep. ``values``: the swept keys' numbers, in spec order."""

    task_id: str
    experiment: str
    seed: int
    smoke: bool
    design: str
    values: tuple[tuple[str, float], ...]
    rig: RigParams
    design_rig: RigParams
    #: ``dsa-mj sweep --controller``: yours in every task (the module or absolute file, :NAME), its
    #: factory's parameters (the ``[controller]`` table of the spec's ``config``, not swept) and the
    #: sha256 of its source; None: the paper's
    controller: str | None = None
    controller_params: tuple[tuple[str, Any], ...] = ()
    controller_sha256: str | None = None
    cell: tuple[int, int] = (1, 1)  #: (its grid cell, of how many), from 1
    shown_grid: tuple[str, ...] = ()  #: its grid values as people read them (:meth:`Axis.show`)
    shown_random: tuple[str, ...] = ()  #: its random draws, likewise

    def label(self) -> str:
        """What the progress lines call it: "cell 3/12: fine.k_N_per_m=46.0 N/m, seed 2" (and its
        random draws in brackets); "seed 2" without a grid."""
        n, of = self.cell
        where = f"cell {n}/{of}: {', '.join(self.shown_grid)}, " if self.shown_grid else ""
        drawn = f" ({', '.join(self.shown_random)})" if self.shown_random else ""
        return f"{where}seed {self.seed}{drawn}"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep specification (see the module docstring)."""

    name: str
    experiment: str
    smoke: bool
    seeds: tuple[int, ...]
    design: str
    record: bool
    nominal: RigParams
    grid: tuple[Axis, ...]
    random: tuple[Axis, ...]
    text: str = ""
    #: ``--controller`` (see :class:`Task`); set by :func:`with_controller`, not by the spec file
    controller: str | None = None
    #: the ``[controller]`` table of the spec's ``config``: its parameters, the same in every task
    controller_params: tuple[tuple[str, Any], ...] = ()
    controller_sha256: str | None = None

    @property
    def axes(self) -> tuple[Axis, ...]:
        return self.grid + self.random

    def tasks(self) -> list[Task]:
        """Every task: seed-major, then the grid's combinations in spec order."""
        out = []
        combos = list(itertools.product(*(a.values for a in self.grid)))
        for seed in self.seeds:
            draws = [(a, a.draw(seed)) for a in self.random]
            for cell, combo in enumerate(combos, start=1):
                chosen = [*zip(self.grid, combo, strict=True), *draws]
                flat: dict[str, float] = {}
                for axis, number in chosen:
                    flat.update(axis.overrides(number, self.nominal))
                rig = self.nominal.updated(unflatten(flat), source=f"{self.name}: seed {seed}")
                design_rig = self.nominal if self.design == "nominal" else rig
                values = tuple((a.key, float(v)) for a, v in chosen)
                mine = {"controller": self.controller, "controller_params": self.controller_params,
                        "controller_sha256": self.controller_sha256} if self.controller else {}
                out.append(Task(task_identity(self.experiment, seed, self.smoke, self.design, values, rig,
                                              design_rig, mine),
                                self.experiment, seed, self.smoke, self.design, values, rig, design_rig,
                                **mine, cell=(cell, len(combos)),
                                shown_grid=tuple(a.show(v) for a, v in zip(self.grid, combo, strict=True)),
                                shown_random=tuple(a.show(v) for a, v in draws)))
        return out


def task_identity(experiment: str, seed: int, smoke: bool, design: str, values: tuple[tuple[str, float], ...],
                  rig: RigParams, design_rig: RigParams, controller: dict[str, Any] | None = None) -> str:
    """A task's id: a digest of everything that decides its result (stable across reruns).
    controller: a user controller's spec, parameters and source hash (``--controller``; without
    one, the ids are those of the paper's controllers, as before)."""
    fields = {"experiment": experiment, "seed": seed, "smoke": smoke, "design": design,
              "values": [[k, repr(v)] for k, v in values], "rig": rig.to_dict(),
              "design_rig": design_rig.to_dict()}
    if controller:
        fields["controller"] = {k: repr(v) for k, v in controller.items()}
    blob = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def with_controller(spec: SweepSpec, text: str) -> SweepSpec:
    """``spec`` with ``--controller`` ``text`` in every task: loaded and probed here, on the nominal
    rig's design, and refused in one line if the experiment takes none
    (:class:`experiments.user_controller.ControllerError`); named by its module or absolute file,
    so every worker loads the same."""
    from dsa_mj.design import make_design
    from experiments.registry import SUITE
    from experiments.user_controller import load, probe, refuse_unless_taken

    refuse_unless_taken(SUITE[spec.experiment], text)
    user = load(text, dict(spec.controller_params))
    probe(user, make_design(params=spec.nominal))
    where = user.spec.file if user.spec.file is not None else user.spec.module
    return dataclasses.replace(spec, controller=f"{where}:{user.spec.name}", controller_sha256=user.sha256)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file (raises ConfigError with the key and the allowed range).
    The file is read once and bounded, as a ``--config`` (dsa_mj/runtime/inputs.py: at most 1 MiB)."""
    path = Path(path)
    try:
        raw = read_input(path, "sweep spec")
        text = raw.decode("utf-8")
    except InputError as e:
        raise ConfigError(str(e)) from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8 TOML) file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return parse_spec(data, name=path.name, base_dir=path.parent, text=text)


def is_study(experiment: str) -> bool:
    """Is ``experiment`` declared a study (``Experiment.study``)? Imports its module."""
    from experiments.registry import SUITE

    return SUITE[experiment].study


def parse_spec(data: dict[str, Any], name: str = "spec", base_dir: Path | None = None,
               text: str = "") -> SweepSpec:
    """Validate a spec given as a dict (the TOML's content); see :func:`load_spec`."""
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise ConfigError(f"{name}: unknown key '{unknown[0]}'; allowed: {', '.join(TOP_LEVEL)}")
    experiments = known_experiments()
    experiment = data.get("experiment")
    if experiment not in experiments:
        raise ConfigError(f"{name}: 'experiment' = {experiment!r} is not an experiment; choose one of: "
                          + ", ".join(experiments))
    if is_study(experiment):
        raise ConfigError(f"{name}: {experiment} is a study, not an experiment a sweep runs (a long search "
                          "with seeds of its own, which a sweep's seeds could overlap); run it with "
                          f"`dsa-mj run {experiment}`")
    smoke, record = (_bool(data, k, name) for k in ("smoke", "record"))
    design = data.get("design", "nominal")
    if design not in DESIGNS:
        raise ConfigError(f"{name}: 'design' = {design!r}; choose one of: {', '.join(DESIGNS)}")
    seeds = _seeds(data.get("seeds", [0]), name)
    nominal, controller_params = RigParams.default(), {}
    if "config" in data:
        if not isinstance(data["config"], str):
            raise ConfigError(f"{name}: 'config' must be the path of a --config TOML file")
        config = load_rig_config((base_dir or Path()) / data["config"])
        nominal, controller_params = config.params, config.controller
    paths = rig_paths(nominal)
    grid, random = (tuple(_axis(name, section, k, v, nominal, paths)
                          for k, v in _entries(data.get(section, {}), name, section).items())
                    for section in ("grid", "random"))
    points = math.prod(len(a.values) for a in grid)
    if len(seeds) * points > MAX_TASKS:
        raise ConfigError(f"{name}: {len(seeds) * points} tasks ({len(seeds)} seeds x {points} grid points), "
                          f"more than the limit of {MAX_TASKS}; split the sweep")
    seen: dict[str, str] = {}
    for axis in grid + random:
        for p in axis.paths:
            if p in seen:
                raise ConfigError(f"{name}: '{p}' is swept twice (by '{seen[p]}' and '{axis.key}')")
            seen[p] = axis.key
    return SweepSpec(name=name, experiment=experiment, smoke=smoke, seeds=seeds, design=design, record=record,
                     nominal=nominal, grid=grid, random=random, text=text,
                     controller_params=tuple(controller_params.items()))


def _bool(data: dict[str, Any], key: str, name: str) -> bool:
    v = data.get(key, False)
    if not isinstance(v, bool):
        raise ConfigError(f"{name}: '{key}' must be true or false, got {v!r}")
    return v


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _seeds(v: Any, name: str) -> tuple[int, ...]:
    if isinstance(v, dict):
        ok = set(v) == {"start", "stop"} and _int(v["start"]) and _int(v["stop"]) and v["stop"] > v["start"]
        if not ok:
            raise ConfigError(f"{name}: 'seeds' as a table must be {{ start = A, stop = B }} with integers "
                              f"A < B (seeds A .. B-1), got {v!r}")
        if v["stop"] - v["start"] > MAX_TASKS:
            raise ConfigError(f"{name}: {v['stop'] - v['start']} seeds, more than the limit of {MAX_TASKS} "
                              "tasks; split the sweep")
        seeds = tuple(range(v["start"], v["stop"]))
    elif isinstance(v, list) and v and all(_int(s) for s in v):
        seeds = tuple(v)
        if len(set(seeds)) < len(seeds):
            raise ConfigError(f"{name}: 'seeds' lists a seed twice: {v!r}")
    else:
        raise ConfigError(f"{name}: 'seeds' must be a non-empty list of integers or "
                          f"{{ start = A, stop = B }}, got {v!r}")
    if min(seeds) < 0:
        raise ConfigError(f"{name}: seeds must be >= 0, got {min(seeds)}")
    return seeds


def _entries(table: Any, name: str, section: str) -> dict[str, Any]:
    """[grid] / [random] entries by dotted key: unquoted dotted keys (``fine.k_N_per_m = ...``)
    arrive nested in a table of their group, a distribution ({ scale = ... }) is an entry's value."""
    if not isinstance(table, dict):
        raise ConfigError(f"{name}: [{section}] must be a table of keys")
    try:
        return flatten(table, descend=lambda key, v: key in GROUPS and not set(v) & set(DISTRIBUTIONS))
    except ValueError as e:  # "fine.k_N_per_m" quoted and fine.k_N_per_m unquoted
        raise ConfigError(f"{name}: [{section}] {e}") from None


def _numbers(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)


def _axis(name: str, section: str, key: str, v: Any, nominal: RigParams,
          paths: dict[str, dataclasses.Field]) -> Axis:
    src = f"{name}: [{section}] '{key}'"
    matched = _match(src, key, paths)
    pattern = len(matched) > 1 or key not in paths
    if section == "grid":
        if _numbers(v):
            kind, numbers, relative = "grid", tuple(v), False
        elif isinstance(v, dict) and set(v) == {"scale"} and _numbers(v["scale"]):
            kind, numbers, relative = "grid", tuple(v["scale"]), True
        else:
            raise ConfigError(f"{src}: expected a list of numbers or {{ scale = [factors] }}, got {v!r}")
    else:
        laws = sorted(set(v) & set(DISTRIBUTIONS)) if isinstance(v, dict) else []
        if len(laws) != 1 or len(v) != 1 or not _numbers(v[laws[0]]) or len(v[laws[0]]) != 2:
            raise ConfigError(f"{src}: expected one of {{ {' | '.join(DISTRIBUTIONS)} = [low, high] }}, "
                              f"got {v!r}")
        kind = laws[0]
        numbers, relative = tuple(float(x) for x in v[kind]), kind in RELATIVE
        if numbers[0] > numbers[1]:
            raise ConfigError(f"{src}: low {numbers[0]:g} > high {numbers[1]:g}")
        if kind.startswith("log") and numbers[0] <= 0:
            raise ConfigError(f"{src}: a log-uniform range needs low > 0, got {numbers[0]:g}")
        ints = [p for p in matched if paths[p].type in ("int", int)]
        if ints:
            raise ConfigError(f"{src}: '{ints[0]}' is an integer parameter; sweep it in [grid] with a list")
    if pattern and not relative:
        raise ConfigError(f"{src}: a pattern matches {', '.join(matched)}; it takes only "
                          "{ scale = ... } or { logscale = ... } (one factor for all)")
    if relative:
        ints = [p for p in matched if paths[p].type in ("int", int)]
        if ints:
            raise ConfigError(f"{src}: '{ints[0]}' is an integer parameter; give absolute values")
    axis = Axis(key=key, paths=matched, kind=kind, values=numbers, relative=relative,
                unit=paths[matched[0]].metadata.get("unit", ""))
    for number in numbers:  # every grid value, both ends of a range: RigParams' own range checks
        nominal.updated(unflatten(axis.overrides(number, nominal)),
                        source=f"{src} = {number:g}" + (" x nominal" if relative else ""))
    return axis


def _match(src: str, key: str, paths: dict[str, dataclasses.Field]) -> tuple[str, ...]:
    if any(c in key for c in "*?["):
        matched = tuple(p for p in paths if fnmatch.fnmatchcase(p, key))
        if not matched:
            raise ConfigError(f"{src}: the pattern matches no rig parameter")
        return matched
    if key in paths:
        return (key,)
    group = key.rpartition(".")[0]
    siblings = [p for p in paths if p.rpartition(".")[0] == group]
    if siblings:
        raise ConfigError(f"{src}: unknown rig parameter; allowed: {', '.join(siblings)}")
    groups = sorted({p.partition(".")[0] for p in paths if "." in p})
    raise ConfigError(f"{src}: unknown rig parameter; keys are GROUP.NAME with GROUP one of "
                      f"{', '.join(groups)} (or fs_hz, substeps)")
