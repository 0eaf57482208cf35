"""The experiments, each declared once, in its own module; everything else derives from it.

An experiment is a module ``experiments/NAME.py`` (or a package ``experiments/NAME/``) whose top
level assigns its declaration, ``EXPERIMENT = Experiment(...)``::

    EXPERIMENT = Experiment(
        paper="Fig. 13", description="Tr3: SMC vs lead-lag ...",
        runs=("smc", "leadlag"), dynamic=True, blueprint="fig13",
        rows=(Row("tr3_error_in_motion", "Tr3 error in motion", "< +-100 nm, both"), ...))

and defines ``run(ctx: RunContext) -> Result`` (experiments/common.py). Its name is its module's
name, written nowhere else: the ``dsa-mj run NAME`` choice, its run folder, its recording. From the
declarations come the choices of ``dsa-mj run``, what ``dsa-mj reproduce`` runs (once, or once per
seed if ``dynamic``; never a ``study``) and the rows of its paper-vs-simulation table (each
``Check`` names its row), and the runs and layout of the experiment's recording.

:data:`SUITE` lists the experiments without importing them (an experiment module loads MuJoCo,
matplotlib and the controllers: seconds): it reads the source of each module of the package with
``ast``, and a module is an experiment iff its top level assigns ``EXPERIMENT = Experiment(...)``
(registry, common, plotting, on_rig and any other helper module are not). Their order is the
paper's, read from the declarations' ``paper`` literal: by the first figure the experiment
reproduces ("Figs. 14, 15, 16, Table 2": 14), an experiment naming no figure after those that do,
the studies (``study=True``) after the paper's experiments, a tie by name. So ``paper`` and
``study`` must be literals; a declaration the listing cannot read is a :class:`DeclarationError`
of one line naming the file and line. A declaration is loaded, by importing its module, the first
time it is asked for (``SUITE[NAME]``), and named after its module then. This module imports
nothing of the project.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import math
import pkgutil
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PACKAGE = "experiments"  # where the experiment modules live
DECLARATION = "EXPERIMENT"  # the top-level name an experiment module assigns its declaration to
FIGURE = re.compile(r"\bFigs?\.\s*(\d+)")  # "Fig. 5", "Figs. 7, 8": the first figure's number
_IDENTIFIER = re.compile(r"^[a-z_][a-z0-9_]*$")


class DeclarationError(ValueError):
    """A declaration (:class:`Experiment`, :class:`Row`, :class:`Claim`) that is malformed, or that
    the registry cannot read from its module's source; one line."""


def _require_identifier(kind: str, value: str) -> None:
    if not isinstance(value, str) or not _IDENTIFIER.match(value):
        raise DeclarationError(f"{kind} {value!r} must be a lower-case identifier (letters, digits, '_')")


@dataclass(frozen=True)
class Row:
    """One line of reproduce's paper-vs-simulation table (docs/design.md §6).

    id: what the experiment's checks name (``Check(row=id, ...)``); quantity: the table's first
    column; paper: what the paper says, as the table prints it. reason: why the simulation is known
    to differ here (docs/design.md §6: a reported difference), stated once in the report if it does;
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
            raise DeclarationError(f"claim {self.label!r}: give either rows or both column and at_most")


@dataclass(frozen=True)
class Experiment:
    """The declaration of one experiment (its module's ``EXPERIMENT``).

    paper: the figures / tables it reproduces ("Fig. 13"), a literal (the listing orders the
        experiments by it); description: one line.
    runs: the runs one recording holds, side by side (e.g. ("smc", "leadlag")); () for one run.
        The trials of a repeated move (learn, repeat) are result.json runs "trial_0", "trial_1", ...
    dynamic: run once per seed of ``reproduce --seeds`` (its checks depend on the random
        processes); otherwise once, with ``--seed``.
    blueprint: the name of its recording's layout, a function of dsa_mj/record/blueprints.py
        (e.g. "fig14_16"); None for the generic layout.
    rows: the report rows its checks feed.
    study: a study beyond the paper's figures (e.g. fastest_move), run with ``dsa-mj run NAME``
        only: ``dsa-mj reproduce`` neither runs nor reports it, so it is not ``dynamic`` and feeds
        no report row (its checks are in its result.json only: ``Check(row=None, ...)``). A
        literal, as ``paper``.
    trajectory_run: the run a move file adds (``--trajectory FILE``, dsa_mj.trajectory.optimal),
        after ``runs``; None: the experiment takes no move file.
    claims: the paper's claims a sweep of it counts (:class:`Claim`), by its own report rows.
    takes_controller: its runs take your controller (``--controller``, experiments/user_controller.py)
        in place of the paper's, and its checks still mean something for it (fast_positioning:
        Table 2's times, the precision at rest, the stroke used). False: its checks are about the rig
        (identification) or about the paper's own controllers (control_comparison, sliding_mode,
        fine_loop): ``--controller`` is refused in one line.
    takes_learn: ``--learn`` makes it learn a feedforward for its moves before judging them
        (fastest_move); False: ``--learn`` is refused in one line.
    module: the module that declares it and defines ``run`` ("experiments.fast_positioning"); not
        written in the declaration: :data:`SUITE` sets it when it loads the module (``SUITE[NAME]``).
    """

    paper: str
    description: str
    runs: tuple[str, ...] = ()
    dynamic: bool = False
    blueprint: str | None = None
    rows: tuple[Row, ...] = ()
    study: bool = False
    trajectory_run: str | None = None
    claims: tuple[Claim, ...] = ()
    takes_controller: bool = False
    takes_learn: bool = False
    module: str = field(default="", init=False)

    def __post_init__(self) -> None:
        for run in self.runs:
            _require_identifier("run", run)
        if len(set(self.runs)) != len(self.runs):
            raise DeclarationError(f"runs {self.runs} repeat a name")
        if self.blueprint is not None:
            _require_identifier("blueprint", self.blueprint)
        ids = [r.id for r in self.rows]
        if len(set(ids)) != len(ids):
            raise DeclarationError(f"row ids {ids} repeat an id")
        if self.study and (self.dynamic or self.rows):
            raise DeclarationError("a study is not reproduced, so it is neither dynamic nor feeds report "
                                   "rows")
        if self.trajectory_run is not None:
            _require_identifier("trajectory run", self.trajectory_run)
            if self.trajectory_run in self.runs:
                raise DeclarationError(f"trajectory run '{self.trajectory_run}' is one of its runs")
        for claim in self.claims:
            unknown = [r for r in claim.rows if r not in ids]
            if unknown:
                raise DeclarationError(f"claim {claim.label!r} names rows {unknown}, not among its rows "
                                       f"{ids}")

    @property
    def name(self) -> str:
        """Its module's name: experiments/NAME.py or experiments/NAME/, the ``dsa-mj run NAME`` choice."""
        return self.module.rpartition(".")[2]

    @property
    def row_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.rows)


def _literal(node: ast.expr, where: str, key: str, kind: type) -> Any:
    try:
        value = ast.literal_eval(node)
    except (ValueError, TypeError):  # not a literal: a name, a call, an expression
        value = None
    if not isinstance(value, kind):
        raise DeclarationError(f"{where}: {DECLARATION}'s {key}= must be a literal {kind.__name__} (the "
                               "registry reads it from the source, without importing the module)")
    return value


def _assigns_declaration(statement: ast.stmt) -> bool:
    """Does the top-level ``statement`` assign ``EXPERIMENT`` (``EXPERIMENT = ...``, annotated or not)?"""
    if isinstance(statement, ast.Assign):
        targets = statement.targets
    elif isinstance(statement, ast.AnnAssign):
        targets = [statement.target]
    else:
        return False
    return any(isinstance(t, ast.Name) and t.id == DECLARATION for t in targets)


def read_declaration(source: bytes, display: str) -> tuple[str, bool] | None:
    """(paper, study) of the declaration that the module source ``source`` assigns to ``EXPERIMENT``
    at its top level, read without running it (the fields the listing needs, literals); None if it
    assigns none (not an experiment). ``display`` names the file in the errors
    (:class:`DeclarationError`)."""
    if DECLARATION.encode() not in source:
        return None  # the common case, without parsing
    try:
        tree = ast.parse(source, filename=display)
    except SyntaxError as e:
        raise DeclarationError(f"{display}:{e.lineno}: {e.msg}") from None
    assigned = [node for node in tree.body if _assigns_declaration(node)]
    if not assigned:
        return None
    where = f"{display}:{assigned[0].lineno}"
    if len(assigned) > 1:
        raise DeclarationError(f"{where}: {DECLARATION} is assigned {len(assigned)} times; declare it once")
    call = assigned[0].value
    func = call.func if isinstance(call, ast.Call) else None
    if (func.id if isinstance(func, ast.Name) else getattr(func, "attr", None)) != "Experiment":
        raise DeclarationError(f"{where}: declare it as {DECLARATION} = Experiment(paper=..., ...)")
    keywords = {k.arg: k.value for k in call.keywords}
    if call.args or None in keywords:
        raise DeclarationError(f"{where}: give Experiment's fields by keyword (paper=..., description=...)")
    for fixed in ("name", "module"):
        if fixed in keywords:
            raise DeclarationError(f"{where}: drop {fixed}=: an experiment is named after its module")
    if "paper" not in keywords:
        raise DeclarationError(f"{where}: {DECLARATION} has no paper= (required)")
    paper = _literal(keywords["paper"], where, "paper", str)
    study = _literal(keywords["study"], where, "study", bool) if "study" in keywords else False
    return paper, study


def paper_order(name: str, paper: str, study: bool) -> tuple[bool, float, str]:
    """The sort key of the paper's order: the paper's experiments by their first figure (those naming
    none after), then the studies; a tie by name."""
    figure = FIGURE.search(paper)
    return study, int(figure.group(1)) if figure else math.inf, name


class Suite:
    """The registry: the experiments of a package, found from its modules' sources, in the paper's
    order; their declarations, loaded on demand.

    names: every experiment module, in the paper's order (Fig. 4 to Fig. 16), then the studies:
        the order of ``dsa-mj run``'s choices, of reproduce's runs and of its figure list.
    """

    def __init__(self, package: str = PACKAGE):
        self.package = package
        self._names: tuple[str, ...] | None = None  # listed on first use
        self._declared: dict[str, Experiment] = {}

    def _list(self) -> tuple[str, ...]:
        spec = importlib.util.find_spec(self.package)
        if spec is None or spec.submodule_search_locations is None:
            raise LookupError(f"{self.package} is not a package")
        found = []
        for info in pkgutil.iter_modules(spec.submodule_search_locations):
            folder = Path(info.module_finder.path)  # type: ignore[union-attr]
            path = folder / info.name / "__init__.py" if info.ispkg else folder / f"{info.name}.py"
            if not path.is_file():
                continue  # no source (a compiled extension): not an experiment
            display = "/".join((*self.package.split("."), *path.relative_to(folder).parts))
            declared = read_declaration(path.read_bytes(), display)
            if declared is not None:
                try:
                    _require_identifier("experiment name", info.name)
                except DeclarationError as e:
                    raise DeclarationError(f"{display}: {e}") from None
                found.append(paper_order(info.name, *declared))
        return tuple(name for *_, name in sorted(found))

    def names(self) -> tuple[str, ...]:
        """Every experiment's name, in order (read from the sources: no module is imported)."""
        if self._names is None:
            self._names = self._list()
        return self._names

    def available(self, name: str) -> bool:
        """Is there an experiment module ``name`` (without importing it)?"""
        return name in self.names()

    def __contains__(self, name: object) -> bool:
        return name in self.names()

    def __getitem__(self, name: str) -> Experiment:
        """The declaration of ``name``; imports its module the first time. KeyError if unknown."""
        if name not in self.names():
            raise KeyError(name)
        if name not in self._declared:
            dotted = f"{self.package}.{name}"
            try:
                module = importlib.import_module(dotted)
            except DeclarationError as e:
                raise DeclarationError(f"{dotted}: {e}") from e
            declared = getattr(module, DECLARATION, None)
            if not isinstance(declared, Experiment):
                raise DeclarationError(f"{dotted}.{DECLARATION} is not an Experiment")
            object.__setattr__(declared, "module", dotted)  # named after its module, once (frozen)
            self._declared[name] = declared
        return self._declared[name]

    def __iter__(self) -> Iterator[Experiment]:
        """Every declaration, in order (imports every experiment module)."""
        return (self[name] for name in self.names())


#: every experiment of the package experiments, in the paper's order; then the studies beyond it
SUITE = Suite()
