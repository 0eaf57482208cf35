"""The README and the documentation site (mkdocs.yml, docs/) say what is true: the site builds with
``mkdocs build --strict`` (every link and anchor resolves, the generated reference pages are made from
the code), every command in their code blocks parses with the real argparse parser (the cheap ones also
run), result.json's documented keys are the written ones, and nothing cites a file outside the
repository or an issue number."""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dsa_mj.cli.main import main, parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
#: pages of the site's nav that other workstreams write (merged separately); until they are in the tree
#: the build gets a stub for each, and the README's links to them are allowed. Empty once they are.
PENDING_PAGES = ("your-controller.md",)
#: command-line words other workstreams add; a line using one is checked once the parser knows it
PENDING_WORDS = ("--controller",)
#: the marker of a code block's lines (from the marker on) that drive a lab rig: parsed, never run
LAB_RIG = "# needs: lab rig"
#: commands cheap enough to run here, in-process (they must exit 0)
CHEAP = (("design",), ("design", "--json"))


def pages() -> list[Path]:
    """The markdown the site and the README are made of (hw/PROTOCOL.md is the protocol page)."""
    return [README, ROOT / "hw" / "PROTOCOL.md", *sorted(DOCS.rglob("*.md"))]


def code_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block."""
    return re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.S | re.M)


def command_lines(text: str) -> list[tuple[str, bool]]:
    """(command, needs a lab rig) of each shell command in the fenced sh/console/bash/plain blocks, split
    at ``&&``, prompts (``host$ ``) and a trailing ``&`` removed."""
    out = []
    for lang, body in code_blocks(text):
        if lang not in ("", "sh", "bash", "console", "shell"):
            continue
        lab = False
        for line in body.splitlines():
            lab = lab or line.strip() == LAB_RIG
            line = re.sub(r"^\S*\$ ", "", line.strip())
            for part in line.split("&&"):
                part = part.strip().removesuffix("&").strip()
                if part and not part.startswith("#"):
                    out.append((part, lab))
    return out


def test_site_builds_strict(tmp_path):
    """``mkdocs build --strict`` of a copy of docs/ (stubs only for the pending pages): any warning (a
    broken link or anchor, a page outside the nav, an API object that does not exist) fails it; the
    generated pages hold every command and every configuration key."""
    docs = tmp_path / "docs"
    shutil.copytree(DOCS, docs)
    for page in PENDING_PAGES:
        if not (docs / page).exists():
            (docs / page).write_text(f"# {page}\n\nWritten by another workstream.\n")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    config.update(docs_dir=str(docs), site_dir=str(tmp_path / "site"),
                  hooks=[str(DOCS / "gen_reference.py")])
    for plugin in config["plugins"]:
        if isinstance(plugin, dict) and "mkdocstrings" in plugin:
            plugin["mkdocstrings"]["handlers"]["python"]["paths"] = [str(ROOT)]
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    build = [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(tmp_path / "mkdocs.yml")]
    done = subprocess.run(build,
                          capture_output=True, text=True, cwd=tmp_path, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stdout + done.stderr
    site = tmp_path / "site"
    commands = (site / "reference" / "commands" / "index.html").read_text()
    sys.path.insert(0, str(DOCS))
    try:
        import gen_reference
    finally:
        sys.path.remove(str(DOCS))
    top, _ = parser()
    for path, _p in gen_reference.subcommands(top, "dsa-mj"):
        assert f"<code>{path}</code>" in commands, path
    configuration = (site / "reference" / "configuration" / "index.html").read_text()
    from dsa_mj.params import RigParams

    def flat(d: dict, prefix: str = "") -> list[str]:
        return [k for key, v in d.items() for k in (flat(v, f"{prefix}{key}.") if isinstance(v, dict)
                                                     else [f"{prefix}{key}"])]

    keys = flat(RigParams.default().to_dict())  # every key to_toml writes: an independent path
    assert [row[0] for row in gen_reference.configuration_rows()] == keys
    for key in keys:
        assert f"<code>{key}</code>" in configuration, key
    page = gen_reference.configuration_page().splitlines()
    for group in [None, *(f for f in dataclasses.fields(RigParams) if dataclasses.is_dataclass(f.type)
                          or f.default_factory is not dataclasses.MISSING)]:
        owner = RigParams if group is None else group.default_factory
        for f in dataclasses.fields(owner):
            if f.default_factory is not dataclasses.MISSING or not f.metadata.get("doc"):
                continue
            key = f.name if group is None else f"{group.name}.{f.name}"
            (row,) = [line for line in page if line.startswith(f"| `{key}` |")]
            assert row.endswith(f"| {' '.join(f.metadata['doc'].split())} |"), row
    protocol = (site / "reference" / "protocol" / "index.html").read_text()
    assert "DSAF" in protocol
    api = (site / "reference" / "api" / "index.html").read_text()
    assert "RigParams" in api and "run_loop" in api
    assert not re.search(r":(class|func|meth|mod|data):<code", api)  # the docstrings' Sphinx roles dropped


def _placeholders(argv: list[str], cwd: Path) -> None:
    """Empty files for the files a documented command reads (configs, move files), in ``cwd``; a path
    into the repository's own folders must exist there."""
    for token in argv:
        value = token.split("=", 1)[-1]
        if not re.search(r"\.(toml|npz|rrd|py)(:\w+)?$", value) or value.startswith("/"):
            continue
        first = value.split("/")[0]
        if (ROOT / first).is_dir() and first != "runs":
            assert (ROOT / value.split(":")[0]).exists(), f"{value} is not in the repository"
            target = cwd / value.split(":")[0]
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(ROOT / value.split(":")[0], target)
        else:
            target = cwd / value
            target.parent.mkdir(parents=True, exist_ok=True)
            target.touch()


def _parse(argv: list[str]) -> str:
    """'' if the real ``dsa-mj`` parser takes ``argv``, else its error."""
    top, _ = parser()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            top.parse_args(argv)
    except SystemExit as e:
        return "" if e.code == 0 else err.getvalue().strip() or f"exit {e.code}"
    return ""


def documented_commands() -> list[tuple[str, str, bool]]:
    return [(page.relative_to(ROOT).as_posix(), line, lab)
            for page in pages() for line, lab in command_lines(page.read_text())]


def test_the_documented_commands_parse(tmp_path, monkeypatch):
    """Every ``dsa-mj ...`` and ``python -m experiments.NAME ...`` in a code block of the README or the
    docs parses with the real parser (its command, options and values); a ``python -m benchmarks.X``
    names a benchmark that has each option; a command that drives a rig other than the local emulator
    is marked as needing a lab rig."""
    from experiments.registry import SUITE

    monkeypatch.chdir(tmp_path)
    checked, pending = 0, []
    for where, line, lab in documented_commands():
        if not re.match(r"(dsa-mj|python3?) ", line):
            continue  # another tool's (pip, dask, ssh, mkdocs) or not a command (a folder listing)
        words = shlex.split(line, comments=True)
        words = words[:-1] if words[-1:] == ["&"] else words
        if words[:1] == ["dsa-mj"]:
            argv = words[1:]
        elif words[:2] in (["python", "-m"], ["python3", "-m"]) and words[2].startswith("experiments."):
            name = words[2].removeprefix("experiments.")
            assert name in SUITE.names(), f"{where}: {line}: no experiment {name}"
            argv = ["run", name, *words[3:]]
        elif words[:2] in (["python", "-m"], ["python3", "-m"]) and words[2].startswith("benchmarks."):
            source = (ROOT / (words[2].replace(".", "/") + ".py")).read_text()
            for flag in (w.split("=")[0] for w in words[3:] if w.startswith("--")):
                assert f'"{flag}"' in source, f"{where}: {line}: {words[2]} has no {flag}"
            checked += 1
            continue
        else:
            continue
        if "--rig" in argv:
            rig = argv[argv.index("--rig") + 1]
            assert lab or rig.startswith("127.0.0.1:"), f"{where}: {line}: drives a lab rig, unmarked"
        _placeholders(argv, tmp_path)
        error = _parse(argv)
        if any(w in argv and w in error for w in PENDING_WORDS):
            pending.append(line)  # the parser does not know it yet: checked once its workstream is merged
            continue
        assert not error, f"{where}: {line}: {error}"
        checked += 1
    assert checked > 40, checked
    assert len(pending) <= 3, pending


@pytest.mark.parametrize("argv", CHEAP, ids=" ".join)
def test_the_cheap_documented_commands_run(argv, capsys):
    """The documented commands cheap enough to run here run and exit 0."""
    assert any(shlex.split(line, comments=True) == ["dsa-mj", *argv]
               for _, line, _ in documented_commands() if line.startswith("dsa-mj "))
    assert main(list(argv)) == 0
    assert capsys.readouterr().out.strip()


def test_no_command_hides_in_an_indented_block():
    """Commands stand in fenced blocks (which the tests read), not in indented ones."""
    for page in pages():
        text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
        for line in text.splitlines():
            assert not re.match(r"^( {4}|\t)\s*(dsa-mj|python3? -m) ", line), f"{page.name}: {line}"


def test_nothing_cites_outside_the_repository():
    """No file outside the repository, no issue number, no link that leaves the tree; the README's
    relative links name files that exist (or a pending page)."""
    outside = re.compile(r"shared/|seed/|/work/|\.\./\.\.|(?-i:\bDESIGN\b)|(^|\s)#\d+\b|issues?/\d+"
                         r"|\bissue #?\d+", flags=re.I | re.M)
    for page in [*pages(), ROOT / "mkdocs.yml"]:
        text = page.read_text()
        for m in outside.finditer(text):
            line = text[: m.start()].count("\n") + 1
            raise AssertionError(f"{page.relative_to(ROOT)}:{line} cites {m.group(0)!r}")
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README.read_text()):
        if re.match(r"\w+://", target):
            continue
        pending = target.removeprefix("docs/") in PENDING_PAGES
        assert (ROOT / target).exists() or pending, f"README.md links to {target}, which is not in the tree"


def _dict_keys(function: ast.FunctionDef, name: str) -> set[str]:
    """The string keys of the dict ``name`` a function builds: its literal and its ``name["key"] =``."""
    keys = set()
    for node in ast.walk(function):
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name) and t.id == name and isinstance(node.value, ast.Dict):
                    keys |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
                if isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name) and t.value.id == name \
                        and isinstance(t.slice, ast.Constant):
                    keys.add(t.slice.value)
    return keys


def _function(path: Path, name: str) -> ast.FunctionDef:
    return next(n for n in ast.walk(ast.parse(path.read_text()))
                if isinstance(n, ast.FunctionDef) and n.name == name)


def test_result_json_keys_are_documented():
    """docs/reference/result-json.md lists exactly the top-level keys experiments/run.py writes, and
    every key of a check (experiments/common.py, Check.to_dict)."""
    page = (DOCS / "reference" / "result-json.md").read_text()
    top = page.split("## Top-level keys")[1].split("\n## ")[0]
    documented = set(re.findall(r"^\| `(\w+)` \|", top, flags=re.M))
    written = _dict_keys(_function(ROOT / "experiments" / "run.py", "_result_json"), "out")
    assert documented == written
    check = page.split("## A check")[1].split("\n## ")[0]
    for key in _dict_keys(_function(ROOT / "experiments" / "common.py", "to_dict"), "d") | {"status"}:
        assert f"`{key}`" in check or f" {key}," in check or f"{{{key}," in check, key


def test_the_readme_is_a_first_page():
    """At most ~200 lines, no measured figures (they live in docs/measured.md with date and machine), and
    its move example is the fastest-move page's (tests/test_trajectory_optimal.py runs the README's)."""
    text = README.read_text()
    assert len(text.splitlines()) <= 200
    prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    figures = re.findall(r"\d+(?:\.\d+)?\s*(?:us|ms|MiB|GiB|min)\b|\d+(?:\.\d+)? s\b|\bRTF\b", prose)
    assert not figures, figures
    (readme_move,) = [b for lang, b in code_blocks(text) if lang == "py" and "time_optimal" in b]
    page = (DOCS / "manual" / "fastest-move.md").read_text()
    assert readme_move in [b for lang, b in code_blocks(page) if lang == "py"]
