"""dsa_mj.runtime.toml_files: the one TOML writer. What it writes tomllib reads back to the very
values given (floats exactly, odd strings and keys included), with the comments asked for."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsa_mj.params import RigParams
from dsa_mj.runtime.toml_files import toml_text, write_toml

RIG = RigParams.default()


def test_a_rig_reads_back_equal_its_tables_in_order():
    text = RIG.to_toml()
    assert tomllib.loads(text) == RIG.to_dict()
    # the values before the tables
    assert text.startswith("fs_hz = 20000.0\nsubsteps = 2\ndelay_ticks = 0.5\n\n[fine]\n")
    assert [ln for ln in text.splitlines() if ln.startswith("[")] == [
        "[fine]", "[coarse]", "[frame]", "[friction]", "[floor]", "[sensor]", "[dac]", "[disturbance]"]


def test_comments_go_beside_their_value_or_table_and_the_header_on_top(tmp_path):
    data = {"format": "dsa-mj move 1", "move": {"start_m": 0.0, "target_m": 0.1}, "a": {"b": {"c": 1}}}
    path = write_toml(tmp_path / "m.toml", data, comments={"move.target_m": "m", "move": "the move"},
                      header="first\nsecond")
    text = path.read_text()
    assert text.splitlines()[:4] == ["# first", "# second", "", 'format = "dsa-mj move 1"']
    assert "[move]  # the move\n" in text and "target_m = 0.1  # m\n" in text
    assert "[a]" not in text and "[a.b]\nc = 1" in text  # a table of tables only: no header of its own
    assert tomllib.loads(text) == data


def test_what_toml_cannot_hold_or_say_is_refused():
    with pytest.raises(TypeError, match=r"'a\.b'"):
        toml_text({"a": {"b": None}})
    with pytest.raises(ValueError, match=r"not in the data: a\.c"):
        toml_text({"a": {"b": 1}}, comments={"a.c": "typo"})
    with pytest.raises(ValueError, match="more than one line"):
        toml_text({"a": 1}, comments={"a": "one\ntwo"})


def test_numpy_scalars_and_tuples_are_written_as_plain_values():
    data = {"n": np.int64(3), "x": np.float64(0.1), "t": (1.0, 2), "inf": math.inf}
    assert tomllib.loads(toml_text(data)) == {"n": 3, "x": 0.1, "t": [1.0, 2], "inf": math.inf}


keys = st.text(min_size=1, max_size=6)
leaves = st.one_of(st.floats(allow_nan=False), st.integers(-2**63, 2**63 - 1), st.booleans(),
                   st.text(max_size=8), st.lists(st.floats(allow_nan=False), max_size=3))
trees = st.recursive(leaves, lambda children: st.dictionaries(keys, children, max_size=4), max_leaves=12)


@given(st.dictionaries(keys, trees, max_size=4))
def test_any_tree_reads_back_the_same(data):
    assert tomllib.loads(toml_text(data)) == data
