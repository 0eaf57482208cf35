"""The experiments, each declared once (dm_control's ``SUITE.add``); everything else derives from it.

An experiment module ``experiments/<name>.py`` declares itself at its top::

    EXPERIMENT = SUITE.add(Experiment(
        name="control_comparison", paper="Fig. 13", description="Tr3: SMC vs lead-lag ...",
        runs=("smc", "leadlag"), dynamic=True, blueprint="fig13",
        rows=(Row("tr3_error_in_motion", "Tr3 error in motion", "< +-100 nm, both"), ...)))

and defines ``run(ctx: RunContext) -> Result`` (experiments/common.py). From the declarations come
the choices of ``dsa-mj run``, what ``dsa-mj reproduce`` runs (once, or once per seed if
``dynamic``; never a ``study``) and the rows of its paper-vs-simulation table (each ``Check``
names its row), and the runs and layout of the experiment's recording.

:data:`SUITE` knows the experiments' names without importing them (an experiment module loads
MuJoCo, matplotlib and the controllers: seconds), from its list at the bottom of this module (the
paper's order; a new experiment adds its name there, as dm_control's suite lists its domains); a
declaration is loaded, by importing its module, the first time it is asked for. This module
imports nothing of the project.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Iterator
from dataclasses import dataclass

PACKAGE = "experiments"  # where the experiment modules live
_IDENTIFIER = re.compile(r"^[a-z_][a-z0-9_]*$")


def _require_identifier(kind: str, value: str) -> None:
    if not isinstance(value, str) or not _IDENTIFIER.match(value):
        raise ValueError(f"{kind} {value!r} must be a lower-case identifier (letters, digits, '_')")


@dataclass(frozen=True)
class Row:
    """One line of reproduce's paper-vs-simulation table (DESIGN section 6).

    id: what the experiment's checks name (``Check(row=id, ...)``); quantity: the table's first
    column; paper: what the paper says, as the table prints it. reason: why the simulation is known
    to differ here (DESIGN section 6: a reported difference), stated once in the report if it does;
    what is particular to one check stays in its note.
    """

    id: str
    quantity: str
    paper: str
    reason: str = ""

    def __post_init__(self) -> None:
        _require_identifier("row id", self.id)


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims a sweep counts the tasks meeting (dsa_mj/sweep/report.py).

    label: the claim, as the sweep's report prints it. Met either when every check feeding the
    report rows ``rows`` passes (the checks' own row ids: ``Check(row=id, ...)``), or when the
    sweep column ``column`` (a ``sim`` figure, flattened with dots, SI units) is at most ``at_most``.
    """

    label: str
    rows: tuple[str, ...] = ()
    column: str | None = None
    at_most: float | None = None

    def __post_init__(self) -> None:
        by_rows, by_column = bool(self.rows), self.column is not None or self.at_most is not None
        if by_rows == by_column or (by_column and (not self.column or self.at_most is None)):
            raise ValueError(f"claim {self.label!r}: give either rows or both column and at_most")


@dataclass(frozen=True)
class Experiment:
    """The declaration of one experiment.

    name: the module ``experiments/<name>.py`` and the ``dsa-mj run NAME`` choice.
    paper: the figures / tables it reproduces ("Fig. 13"); description: one line.
    runs: the runs one recording holds, side by side (e.g. ("smc", "leadlag")); () for one run.
    dynamic: run once per seed of ``reproduce --seeds`` (its checks depend on the random
        processes); otherwise once, with ``--seed``.
    blueprint: the name of its recording's layout, a function of dsa_mj/record/blueprints.py
        (e.g. "fig14_16"); None for the generic layout.
    rows: the report rows its checks feed.
    study: a study beyond the paper's figures (e.g. fastest_move), run with ``dsa-mj run NAME``
        only: ``dsa-mj reproduce`` neither runs nor reports it, so it is not ``dynamic`` and feeds
        no report row (its checks are in its result.json only: ``Check(row=None, ...)``).
    trajectory_run: the run a move file adds (``--trajectory FILE``, dsa_mj.trajectory.optimal),
        after ``runs``; None: the experiment takes no move file.
    claims: the paper's claims a sweep of it counts (:class:`Claim`), by its own report rows.
    """

    name: str
    paper: str
    description: str
    runs: tuple[str, ...] = ()
    dynamic: bool = False
    blueprint: str | None = None
    rows: tuple[Row, ...] = ()
    study: bool = False
    trajectory_run: str | None = None
    claims: tuple[Claim, ...] = ()

    def __post_init__(self) -> None:
        _require_identifier("experiment name", self.name)
        for run in self.runs:
            _require_identifier(f"{self.name}: run", run)
        if len(set(self.runs)) != len(self.runs):
            raise ValueError(f"{self.name}: runs {self.runs} repeat a name")
        if self.blueprint is not None:
            _require_identifier(f"{self.name}: blueprint", self.blueprint)
        ids = [r.id for r in self.rows]
        if len(set(ids)) != len(ids):
            raise ValueError(f"{self.name}: row ids {ids} repeat an id")
        if self.study and (self.dynamic or self.rows):
            raise ValueError(f"{self.name}: a study is not reproduced, so it is neither dynamic nor "
                             "feeds report rows")
        if self.trajectory_run is not None:
            _require_identifier(f"{self.name}: trajectory run", self.trajectory_run)
            if self.trajectory_run in self.runs:
                raise ValueError(f"{self.name}: trajectory run '{self.trajectory_run}' is one of its runs")
        for claim in self.claims:
            unknown = [r for r in claim.rows if r not in ids]
            if unknown:
                raise ValueError(f"{self.name}: claim {claim.label!r} names rows {unknown}, not among its "
                                 f"rows {ids}")

    @property
    def module(self) -> str:
        """The module that implements it (and defines ``run``)."""
        return f"{PACKAGE}.{self.name}"

    @property
    def row_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.rows)



class Suite:
    """The registry: the experiments' names in order, and their declarations, loaded on demand.

    names: every experiment module, in the paper's order (Fig. 4 to Fig. 16), then the studies:
        the order of ``dsa-mj run``'s choices, of reproduce's runs and of its figure list.
    """

    def __init__(self, names: tuple[str, ...]):
        for name in names:
            _require_identifier("experiment name", name)
        if len(set(names)) != len(names):
            raise ValueError(f"experiment names {names} repeat a name")
        self._names = tuple(names)
        self._declared: dict[str, Experiment] = {}

    def add(self, experiment: Experiment) -> Experiment:
        """Register ``experiment`` (called once, by its own module); returns it.

        A module imported twice (``python -m experiments.NAME`` runs it as ``__main__`` too)
        declares the same thing twice: the first declaration is kept. Two different declarations
        of one name are an error, as is a name missing from :meth:`names`.
        """
        name = experiment.name
        if name not in self._names:
            raise ValueError(f"experiment '{name}' is not in the registry's list of names: add it to "
                             f"SUITE in {__name__} ({', '.join(self._names)})")
        known = self._declared.get(name)
        if known is not None and known != experiment:
            raise ValueError(f"experiment '{name}' is declared twice, differently")
        return self._declared.setdefault(name, experiment)

    def names(self) -> tuple[str, ...]:
        """Every experiment's name, in order (no module is imported)."""
        return self._names

    def available(self, name: str) -> bool:
        """Does its module exist (without importing it)?"""
        import importlib.util

        return name in self._names and importlib.util.find_spec(f"{PACKAGE}.{name}") is not None

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __getitem__(self, name: str) -> Experiment:
        """The declaration of ``name``; imports its module the first time. KeyError if unknown."""
        if name not in self._names:
            raise KeyError(name)
        if name not in self._declared:
            importlib.import_module(f"{PACKAGE}.{name}")
            if name not in self._declared:
                raise LookupError(f"experiments/{name}.py does not declare itself: it must call "
                                  f"SUITE.add(Experiment(name='{name}', ...))")
        return self._declared[name]

    def __iter__(self) -> Iterator[Experiment]:
        """Every declaration, in order (imports every experiment module)."""
        return (self[name] for name in self._names)


#: every experiment of the paper, in its figures' order; then the studies beyond it
SUITE = Suite((
    "frequency_response",
    "floor_disturbance",
    "friction",
    "fine_loop",
    "sliding_mode",
    "control_comparison",
    "fast_positioning",
    "fastest_move",
))
