"""dsa_mj.runtime.files: the one atomic writer (the old content or the new one, never a part), and
dsa_mj.runtime.dotted: the one pair between nested dicts and dotted keys."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest

from dsa_mj.runtime.dotted import flatten, unflatten
from dsa_mj.runtime.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    umask,
)


def test_atomic_json_keeps_the_old_file_when_the_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "result.json"
    atomic_write_json(path, {"v": 1})

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="No space"):
        atomic_write_json(path, {"v": 2})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"v": 1} and sorted(p.name for p in tmp_path.iterdir()) == [
        "result.json"]


def test_a_writer_that_fails_or_is_interrupted_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "map.npz"
    atomic_write_bytes(path, b"old")

    def half_then(error):
        def write(f):
            f.write(b"half a fi")
            raise error
        return write

    for error in (ValueError("no"), KeyboardInterrupt()):
        with pytest.raises(type(error)):
            atomic_write(path, half_then(error))
        assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["map.npz"]


def test_the_writers_write_what_they_are_given_with_a_plain_files_mode(tmp_path):
    x = np.arange(5.0)
    npz = atomic_write(tmp_path / "a.npz", lambda f: np.savez(f, x=x))
    assert np.array_equal(np.load(npz)["x"], x)
    csv = atomic_write(tmp_path / "a.csv", lambda f: np.savetxt(f, x, fmt="%.17g"), text=True)
    assert np.array_equal(np.loadtxt(csv), x)
    assert atomic_write_text(tmp_path / "t.md", "µm\n").read_bytes() == "µm\n".encode()
    assert json.loads(atomic_write_json(tmp_path / "n.json", {"a": math.nan}, allow_nan=True).read_text())
    for p in tmp_path.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask(), p  # not mkstemp's 0600


def test_flatten_gives_every_leaf_its_dotted_key_and_unflatten_undoes_it():
    tree = {"fs_hz": 2e4, "fine": {"k_N_per_m": 42.0, "file": ""}, "sim": {"tr1": {"w": [1.0, 2.0]}}}
    flat = flatten(tree)
    assert flat == {"fs_hz": 2e4, "fine.k_N_per_m": 42.0, "fine.file": "", "sim.tr1.w": [1.0, 2.0]}
    assert unflatten(flat) == tree
    assert flatten(tree, lists=True)["sim.tr1.w.1"] == 2.0  # list items by index (sweep columns)
    assert flatten({"a": {}, "b": []}, lists=True) == {}  # nothing to name
    # descend: a table that is a value (a sweep's { scale = [...] }) stays whole
    spec = {"fine": {"k_N_per_m": {"scale": [0.9]}}, "frame.m_kg": [5.0]}
    assert flatten(spec, descend=lambda key, t: "scale" not in t) == {
        "fine.k_N_per_m": {"scale": [0.9]}, "frame.m_kg": [5.0]}


@pytest.mark.parametrize("tree", [{"a.b": 1, "a": {"b": 2}}, {"a": {"b": 2}, "a.b": 1}])
def test_two_values_of_one_dotted_key_are_refused(tree):
    with pytest.raises(ValueError, match=r"'a\.b' names two values"):
        flatten(tree)


@pytest.mark.parametrize("flat", [{"a": 1, "a.b": 2}, {"a.b": 2, "a": 1}, {"a.b.c": 1, "a.b": 2}])
def test_a_key_that_is_a_value_and_a_table_is_refused(flat):
    with pytest.raises(ValueError, match="a value and a table"):
        unflatten(flat)
