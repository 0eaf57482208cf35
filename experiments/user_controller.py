"""Your own controller in an experiment: ``--controller MODULE:NAME`` or ``--controller FILE.py:NAME``
(``dsa-mj run``, ``reproduce``, ``sweep``; docs/your-controller.md).

NAME is a factory called as ``NAME(design, **params)``: ``design`` is what
:func:`dsa_mj.design.make_design` returns for the run's rig (the one the controllers are designed
from: ``--config``, ``--design-config``, a calibrated rig's file), ``params`` the ``[controller]``
table of the run's ``--config`` (passed through as it is; not a rig parameter). It returns the
controller, which the experiment runs in place of the paper's: any object the loop takes
(:mod:`dsa_mj.loop.interface`).

Everything is checked before anything moves (:func:`prepare`), each problem one line
(:class:`ControllerError`, a user error: exit code 2): the text (``foo``: no ``:NAME``), a missing
file or module, a module that does not import, no NAME in it, a NAME that is not callable or
refuses ``(design, **params)``, a controller lacking a member the loop needs, and one whose
``reset`` or ``step`` raises or returns junk on a probe (a few ticks at rest, off any rig).
Experiments whose checks are about the paper's own controllers refuse it
(``Experiment.takes_controller``).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dsa_mj.design import Design
    from experiments.registry import Experiment

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MODULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
#: how the option reads in messages
FORMS = "MODULE:NAME or FILE.py:NAME"
#: the probe: this many ticks at rest at mid-travel (m), the reference held there
PROBE_TICKS = 3
PROBE_X_M = 0.05


class ControllerError(ValueError):
    """``--controller`` cannot be used: the one line saying why (a user error, exit code 2)."""


@dataclass(frozen=True)
class ControllerSpec:
    """A parsed ``--controller``: the module (dotted) or the file (absolute) and the factory's name."""

    text: str
    name: str
    module: str | None = None
    file: Path | None = None

    @property
    def where(self) -> str:
        return str(self.file) if self.file is not None else str(self.module)


def parse_spec(text: str) -> ControllerSpec:
    """``MODULE:NAME`` or ``FILE.py:NAME`` (ControllerError for anything else, or a file that is not
    there); a file is made absolute (a sweep's workers load it from elsewhere)."""
    where, sep, name = str(text).strip().rpartition(":")
    if not sep or not where or not _NAME.match(name):
        raise ControllerError(f"--controller {text!r}: expected {FORMS} "
                              "(e.g. examples/python_controller.py:make)")
    if where.endswith(".py"):
        path = Path(where).expanduser()
        if not path.is_file():
            what = "is not a file" if path.exists() else "not found"
            raise ControllerError(f"--controller {text!r}: {where} {what}")
        return ControllerSpec(text=str(text), name=name, file=path.resolve())
    if not _MODULE.match(where):
        raise ControllerError(f"--controller {text!r}: {where!r} is neither a module name nor a .py file "
                              f"(expected {FORMS})")
    return ControllerSpec(text=str(text), name=name, module=where)


def _module_of(spec: ControllerSpec) -> Any:
    """The module the spec names, imported (a file under a name of its own, once per content)."""
    try:
        if spec.file is None:
            try:
                found = importlib.util.find_spec(spec.module)
            except ModuleNotFoundError:  # a parent package is not there
                found = None
            if found is None:
                raise ControllerError(f"--controller {spec.text!r}: no module {spec.module!r} on the path")
            return importlib.import_module(spec.module)
        dotted = importable_name(spec.file)
        if dotted is not None:  # the same module as an ordinary import of it
            return importlib.import_module(dotted)
        dotted = file_module_name(spec.file)
        if dotted in sys.modules:
            return sys.modules[dotted]
        loader = importlib.util.spec_from_file_location(dotted, spec.file)
        module = importlib.util.module_from_spec(loader)
        sys.modules[dotted] = module  # dataclasses and pickling look their module up
        try:
            loader.loader.exec_module(module)
        except BaseException:
            del sys.modules[dotted]
            raise
        return module
    except ControllerError:
        raise
    except SyntaxError as e:
        raise ControllerError(f"--controller {spec.text!r}: {e.filename}:{e.lineno}: {e.msg}") from None
    except Exception as e:
        raise ControllerError(f"--controller {spec.text!r}: importing {spec.where} raised "
                              f"{type(e).__name__}: {_line(e)}") from None


def importable_name(path: Path) -> str | None:
    """The dotted name under which ``path`` is imported from ``sys.path`` (``examples.python_controller``
    with the repository on the path), or None if no ordinary import reaches that very file."""
    for entry in sys.path:
        try:
            parts = path.relative_to(Path(entry or os.getcwd()).resolve()).with_suffix("").parts
        except (ValueError, OSError):
            continue
        if not parts or not all(p.isidentifier() for p in parts):
            continue
        name = ".".join(parts)
        try:
            found = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            continue
        if found is not None and found.origin and Path(found.origin).resolve() == path:
            return name
    return None


def file_module_name(path: Path) -> str:
    """The module name a file outside ``sys.path`` is loaded under: its dotted path from the working
    folder if it is inside it and that name is free (``mine.py``: ``mine``), else one of its own
    (``dsa_mj_user_controller_<digest of the path>``). Stable for the file: numba's cache
    (``cache=True``) refers to a compiled function's module by name, so a file must always be
    loaded under the same one."""
    try:
        parts = path.relative_to(Path.cwd().resolve()).with_suffix("").parts
    except ValueError:
        parts = ()
    name = ".".join(parts)
    if parts and all(p.isidentifier() for p in parts):
        held = sys.modules.get(name)
        if held is not None and Path(getattr(held, "__file__", "") or "").resolve() == path:
            return name
        try:
            free = held is None and importlib.util.find_spec(name) is None
        except (ImportError, ValueError):  # its package is not importable: nothing else has the name
            free = held is None
        if free:
            return name
    return "dsa_mj_user_controller_" + hashlib.sha256(str(path).encode()).hexdigest()[:16]


def _line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else "(no message)"


def source_sha256(spec: ControllerSpec, module: Any) -> str | None:
    """The sha256 of the controller's source file (what result.json records of it), None if it has none."""
    path = spec.file or getattr(module, "__file__", None)
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None


@dataclass(frozen=True)
class UserController:
    """A checked ``--controller``: its spec, the factory, the ``[controller]`` params and what
    result.json records of it (:meth:`provenance`)."""

    spec: ControllerSpec
    factory: Callable[..., Any] = field(repr=False)
    params: Mapping[str, Any] = field(default_factory=dict)
    sha256: str | None = None

    @property
    def label(self) -> str:
        """How reports name it: the text given (``examples/python_controller.py:make``)."""
        return self.spec.text

    def build(self, design: Design) -> Any:
        """``NAME(design, **params)``: a fresh controller (ControllerError if the factory refuses)."""
        try:
            return self.factory(design, **self.params)
        except Exception as e:
            args = ", ".join(["design", *(f"{k}={v!r}" for k, v in self.params.items())])
            raise ControllerError(f"--controller {self.spec.text!r}: {self.spec.name}({args}) raised "
                                  f"{type(e).__name__}: {_line(e)}") from None

    def provenance(self) -> dict[str, Any]:
        return {"spec": self.spec.text, "name": self.spec.name, "module": self.spec.module,
                "file": None if self.spec.file is None else str(self.spec.file), "sha256": self.sha256,
                "params": dict(self.params)}


def load(text: str, params: Mapping[str, Any] | None = None) -> UserController:
    """Parse ``--controller`` and find its factory (ControllerError, one line, for each problem);
    ``params``: the config's ``[controller]`` table."""
    spec = parse_spec(text)
    module = _module_of(spec)
    factory = getattr(module, spec.name, None)
    if factory is None:
        names = sorted(n for n, v in vars(module).items() if callable(v) and not n.startswith("_")
                       and getattr(v, "__module__", None) == module.__name__)
        there = f"; it defines {', '.join(names)}" if names else ""
        raise ControllerError(f"--controller {text!r}: {spec.where} has no {spec.name!r}{there}")
    if not callable(factory):
        raise ControllerError(f"--controller {text!r}: {spec.name} is a {type(factory).__name__}, not a "
                              "factory called as NAME(design, **params)")
    return UserController(spec, factory, dict(params or {}), source_sha256(spec, module))


def probe(user: UserController, design: Design) -> None:
    """Build a controller and run it for :data:`PROBE_TICKS` ticks at rest (x_f = r = mid-travel),
    off any rig: the interface it must have (:func:`dsa_mj.loop.interface.check_controller`), and
    ``reset`` / ``step`` that neither raise nor return junk (step: two finite numbers, volts).
    ControllerError (one line) otherwise."""
    from dsa_mj.loop.interface import (
        ControllerInterfaceError,
        check_controller,
        is_finite_command,
        missing_members,
    )
    from dsa_mj.loop.signals import ControllerSignals
    from dsa_mj.record.channels import RESERVED_NAMES

    who = f"--controller {user.spec.text!r}: the controller {user.spec.name}() returned"
    ctrl = user.build(design)
    try:
        check_controller(ctrl, f"--controller {user.spec.text!r}: the {type(ctrl).__name__} that "
                               f"{user.spec.name}() returned")
    except ControllerInterfaceError as e:
        raise ControllerError(str(e)) from None
    try:
        ctrl.reset(x_f0=PROBE_X_M)
    except Exception as e:
        raise ControllerError(f"{who} a {type(ctrl).__name__} whose reset(x_f0={PROBE_X_M}) raised "
                              f"{type(e).__name__}: {_line(e)}") from None
    try:  # the signals it declares of its own (recorded_signals), readable after its reset
        declared = ControllerSignals.of(ctrl)
        declared.check_readable(type(ctrl).__name__)
    except ValueError as e:
        raise ControllerError(f"--controller {user.spec.text!r}: {e}") from None
    reserved = [n for n in declared.names if n in RESERVED_NAMES]
    if reserved:
        raise ControllerError(f"--controller {user.spec.text!r}: {type(ctrl).__name__}.recorded_signals "
                              f"names {', '.join(reserved)}, which a recording keeps for its time axis; "
                              "rename it")
    for n in range(PROBE_TICKS):
        call = f"step(x_f={PROBE_X_M}, r={PROBE_X_M}, r_d=0.0, r_dd=0.0) at probe tick {n}"
        try:
            u = ctrl.step(PROBE_X_M, PROBE_X_M, 0.0, 0.0)
        except Exception as e:
            raise ControllerError(f"{who} a {type(ctrl).__name__} whose {call} raised {type(e).__name__}: "
                                  f"{_line(e)}") from None
        if not is_finite_command(u):
            raise ControllerError(f"{who} a {type(ctrl).__name__} whose {call} returned {_short(u)}, not two "
                                  "finite numbers (u_f, u_c) in V")
        junk = missing_members(ctrl)
        if junk:
            raise ControllerError(f"{who} a {type(ctrl).__name__} whose {', '.join(junk)} after a step "
                                  "is not a real number (the loop records it every tick)")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def refuse_unless_taken(experiment: Experiment, user: str | None) -> None:
    """With ``--controller``, an experiment whose checks are about the paper's own controllers
    refuses it (ControllerError, one line naming those that take one)."""
    if user is None or experiment.takes_controller:
        return
    from experiments.registry import SUITE

    takers = ", ".join(e.name for e in SUITE if e.takes_controller)
    raise ControllerError(f"{experiment.name} takes no --controller: its checks are about the rig or the "
                          f"paper's own controllers; these run yours: {takers}")
