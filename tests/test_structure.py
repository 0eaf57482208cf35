"""House rules that keep guarding as the code grows (DEVELOPERS.md): small modules, and no private
name (``_x``) of one project module imported or read in another. Parsed with ``ast``, not run."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

from dsa_mj import FLOORS

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 600
SIZED = ("dsa_mj", "hw", "experiments")  # where no module may exceed MAX_LINES
PROJECT = ("dsa_mj", "hw", "experiments", "benchmarks", "tests")  # the project's top-level packages

# Known violations still to remove (an entry that no longer occurs fails the test).
KNOWN_PRIVATE_IMPORTS: set[tuple[str, str]] = set()
KNOWN_FOREIGN_ATTRIBUTES: set[tuple[str, str]] = set()
# Private attributes of third-party objects the project reads on purpose (not project names).
THIRD_PARTY_PRIVATE = {
    ("dsa_mj/sim/plant.py", "m._address"),  # MuJoCo: MjModel/MjData buffer address (zero-copy views)
    ("dsa_mj/sim/plant.py", "self.data._address"),
    ("dsa_mj/record/web.py", "os._exit"),  # the standard library's exit without cleanup, in a forked child
}


def _modules(packages: tuple[str, ...]) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_project(module: str) -> bool:
    return module.split(".")[0] in PROJECT


def _absolute(node: ast.ImportFrom, path: Path) -> str:
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    base = package[: len(package) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _private_uses(path: Path) -> tuple[set[str], set[str]]:
    """(private names of other project modules imported or read, private attributes read on an object
    whose module does not define them)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = _module_name(path)
    imported: dict[str, str] = {}  # local name -> dotted path of a project module or object
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = _absolute(node, path)
            if not _is_project(module):
                continue
            for a in node.names:
                if _is_private(a.name) and module != me:
                    found.add(f"{module}.{a.name}")
                imported[a.asname or a.name] = f"{module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if _is_project(a.name):
                    imported[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
                    found.update(a.name for part in a.name.split(".") if _is_private(part))

    def resolve(expr: ast.expr) -> str | None:
        chain = []
        while isinstance(expr, ast.Attribute):
            chain.append(expr.attr)
            expr = expr.value
        if isinstance(expr, ast.Name) and expr.id in imported:
            return ".".join([imported[expr.id], *reversed(chain)])
        return None

    defined: set[str] = set()  # every name this module binds (attributes included)
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, (ast.Store, ast.Del)):
            defined.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            defined.add(node.id)
        elif isinstance(node, ast.arg):
            defined.add(node.arg)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            defined.add(node.value)  # __slots__, setattr(self, "_x", ...)
    foreign: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            target = resolve(node.value)
            if target is not None and target != me:
                found.add(f"{target}.{node.attr}")
            elif node.attr not in defined:
                foreign.add(ast.unparse(node))
        elif isinstance(node, ast.Call) and len(node.args) >= 2:  # getattr(mod, "_x"), monkeypatch.setattr
            name = node.args[1]
            target = resolve(node.args[0])
            if (target is not None and target != me and isinstance(name, ast.Constant)
                    and isinstance(name.value, str) and _is_private(name.value)):
                found.add(f"{target}.{name.value}")
    return found, foreign


@pytest.mark.parametrize("path", _modules(SIZED), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_exceeds_the_line_limit(path):
    n = len(path.read_text().splitlines())
    assert n <= MAX_LINES, f"{path.relative_to(ROOT)} has {n} lines (at most {MAX_LINES}): split it by job"


def _all_uses() -> tuple[set[tuple[str, str]], set[tuple[str, str]]]:
    imports, attributes = set(), set()
    for path in _modules(PROJECT):
        rel = path.relative_to(ROOT).as_posix()
        found, foreign = _private_uses(path)
        imports |= {(rel, f) for f in found}
        attributes |= {(rel, f) for f in foreign}
    return imports, attributes


def test_no_module_imports_or_reads_a_private_name_of_another():
    imports, _ = _all_uses()
    new = sorted(imports - KNOWN_PRIVATE_IMPORTS)
    assert not new, "private names used across modules (make them public or keep them local):\n" + "\n".join(
        f"  {m}: {name}" for m, name in new)
    stale = sorted(KNOWN_PRIVATE_IMPORTS - imports)
    assert not stale, f"fixed, remove from KNOWN_PRIVATE_IMPORTS: {stale}"


def test_no_module_reads_a_private_attribute_it_does_not_define():
    """``obj._x`` where this module never binds ``_x``: someone else's private state (e.g. a plant's
    slot index read by the loop), a private attribute of a base class in another module included."""
    _, attributes = _all_uses()
    allowed = KNOWN_FOREIGN_ATTRIBUTES | THIRD_PARTY_PRIVATE
    new = sorted(attributes - allowed)
    assert not new, "private attributes read across modules (give the owner a public API):\n" + "\n".join(
        f"  {m}: {name}" for m, name in new)
    stale = sorted(KNOWN_FOREIGN_ATTRIBUTES - attributes)
    assert not stale, f"fixed, remove from KNOWN_FOREIGN_ATTRIBUTES: {stale}"


def test_the_checks_see_what_they_must(tmp_path, monkeypatch):
    """The scanner itself: each form of a cross-module private use is found, local use is not."""
    pkg = tmp_path / "dsa_mj"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("_x = 1\nclass A:\n    def __init__(self):\n        self._y = 2\n"
                              "    def same(self, other):\n        return other._y + self._y + _x\n")
    (pkg / "b.py").write_text(
        "import dsa_mj.a as a\nfrom dsa_mj import a as aa\nfrom dsa_mj.a import _x\nfrom .a import A\n\n"
        "def f(obj, monkeypatch):\n    monkeypatch.setattr(aa, '_u', 3)\n"
        "    return a._v + A._y + obj._z + getattr(a, '_w')\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    assert _private_uses(pkg / "a.py") == (set(), set())
    found, foreign = _private_uses(pkg / "b.py")
    assert found == {"dsa_mj.a._x", "dsa_mj.a._u", "dsa_mj.a._v", "dsa_mj.a.A._y", "dsa_mj.a._w"}
    assert foreign == {"obj._z"}


def _import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports, anywhere in its body (lazy imports included)."""
    modules = {_module_name(p): p for p in _modules(SIZED)}

    def owner(name: str) -> str | None:  # the module a dotted name lives in
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(owner(a.name) for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                module = _absolute(node, path)
                targets.update(owner(f"{module}.{a.name}") for a in node.names)
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle of ``graph`` (as a path that ends where it starts), or []."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        path.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return [*path[path.index(t):], t]
            if t not in state and (found := visit(t)):
                return found
        state[m] = 2
        path.pop()
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_no_import_cycle_among_the_projects_modules():
    """Arrows point one way (docs/design.md §2): no module imports, even lazily, one that imports it back."""
    cycle = _cycle(_import_graph())
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []


# -- the floors of the house ------------------------------------------------------------------------------
#: the project's layers, bottom first (declared once, in the package's face: dsa_mj.FLOORS): a module
#: imports only from its own layer or those below it. A new package or module must be placed there (test
#: below) before it can be imported.
LAYERS: tuple[tuple[str, ...], ...] = FLOORS
#: imports that no floor order allows, whatever the floors
NEVER: tuple[tuple[str, str, str], ...] = (
    ("dsa_mj.control", "mujoco", "controllers never import mujoco"),
    ("dsa_mj.control", "dsa_mj.sim", "controllers never know the simulated rig"),
    ("dsa_mj.sim", "dsa_mj.control", "the simulated rig never knows a controller"),
    ("dsa_mj.measure", "mujoco", "the measurement toolkit works on any record"),
)
#: entry points that hand a command to the top floor (``python -m experiments.NAME`` is ``dsa-mj run NAME``)
ENTRY_POINTS: set[tuple[str, str]] = {("experiments", "dsa_mj.cli.main")}


def _layer_of(module: str) -> int | None:
    if module == "dsa_mj":  # the package's face: its docstring maps the floors, it imports nothing
        return 0
    for i, layer in enumerate(LAYERS):
        if any(module == unit or module.startswith(unit + ".") for unit in layer):
            return i
    return None


def _all_imports() -> dict[str, set[str]]:
    """module -> every dotted name it imports anywhere in its body (third-party ones included)."""
    out: dict[str, set[str]] = {}
    for path in _modules(SIZED):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                module = _absolute(node, path)
                names.update(f"{module}.{a.name}" for a in node.names)
        out[_module_name(path)] = names
    return out


def test_every_module_stands_on_a_floor():
    unplaced = sorted(m for m in _import_graph() if _layer_of(m) is None)
    assert not unplaced, f"modules in no layer of LAYERS (place their package there): {unplaced}"


def test_every_import_points_down_or_level():
    """A module imports only from its own floor or below (lazy imports included): the arrows point one way."""
    up = sorted(f"{m} (floor {_layer_of(m)}) -> {t} (floor {_layer_of(t)})"
                for m, targets in _import_graph().items() for t in targets
                if _layer_of(t) > _layer_of(m) and (m, t) not in ENTRY_POINTS)
    assert not up, "imports that point up a floor:\n  " + "\n  ".join(up)


def test_what_never_imports_what():
    found = sorted(f"{m} imports {name}: {why}" for m, names in _all_imports().items()
                   for unit, banned, why in NEVER if m == unit or m.startswith(unit + ".")
                   for name in names if name == banned or name.startswith(banned + "."))
    assert not found, "\n".join(found)


def test_the_floor_rule_sees_an_upward_import(monkeypatch):
    monkeypatch.setitem(globals(), "LAYERS", (("a",), ("b",)))
    assert (_layer_of("a.x"), _layer_of("b"), _layer_of("c")) == (0, 1, None)


def test_the_readmes_what_is_where_is_the_tree():
    """README.md's "What is where" is what docs/what_is_where.py makes of the tree and its docstrings."""
    spec = importlib.util.spec_from_file_location("what_is_where", ROOT / "docs" / "what_is_where.py")
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    assert generator.in_readme((ROOT / "README.md").read_text()) == generator.table(), (
        "README.md's What is where is stale: run python docs/what_is_where.py --write")
