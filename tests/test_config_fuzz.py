"""A config file of any content is loaded and designed from, or refused with a one-line
ConfigError: hypothesis over random bytes and over TOML built from the
rig's own tables and keys with extreme values. What the CLI does with the file before an
experiment runs: load it (``load_rig_config``) and design the controllers from it
(``RunContext.make_design``); the user-error filter (dsa_mj/runtime/usererrors.py) turns a ConfigError
into one line and exit 2, anything else would be a traceback.

Before: the design's ValueErrors (e.g. "the fine loop with decoupling is unstable" for
``[fine] K_af_N_per_V = 1.0``, "Failed to find a finite solution" for ``k_N_per_m = 0``) escaped
as tracebacks; RunContext.make_design let them through."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsa_mj.params import ConfigError, RigParams, load_rig_config
from dsa_mj.runtime.toml_files import toml_text
from dsa_mj.runtime.usererrors import is_user_error, one_line
from experiments.common import RunContext, RunOptions
from experiments.registry import SUITE

RIG = RigParams.default()
KEYS = {g.name: [f.name for f in dataclasses.fields(getattr(RIG, g.name))]
        for g in dataclasses.fields(RIG) if dataclasses.is_dataclass(getattr(RIG, g.name))}
TOP = [f.name for f in dataclasses.fields(RIG) if f.name not in KEYS]

extreme = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.integers(-10**30, 10**30),
                    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, 1.0, 0.5]), st.booleans(),
                    st.text(max_size=5))


@st.composite
def rig_tables(draw):
    """A dict shaped like a rig config: known tables and keys (mostly), a few unknown ones."""
    data = {}
    for group in draw(st.lists(st.sampled_from([*KEYS, "nonsense"]), max_size=3, unique=True)):
        keys = KEYS.get(group, ["x"])
        data[group] = draw(st.dictionaries(st.sampled_from([*keys, "typo_key"]), extreme, max_size=3))
    data.update(draw(st.dictionaries(st.sampled_from(TOP), extreme, max_size=2)))
    return data


def _context(params: RigParams, tmp_path) -> RunContext:
    return RunContext(experiment=SUITE["sliding_mode"], options=RunOptions(), params=params,
                      design_params=params, folder=tmp_path, figures=tmp_path)


def _load_and_design(path, tmp_path) -> None:
    try:
        cfg = load_rig_config(path)
        _context(cfg.params, tmp_path).make_design()
    except ConfigError as e:
        assert is_user_error(e) and "\n" not in one_line(e) and one_line(e)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(content=st.binary(max_size=200))
def test_any_bytes_load_or_are_one_config_error(tmp_path, content):
    path = tmp_path / "rig.toml"
    path.write_bytes(content)
    _load_and_design(path, tmp_path)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=rig_tables())
def test_any_rig_table_loads_and_designs_or_is_one_config_error(tmp_path, data):
    path = tmp_path / "rig.toml"
    try:
        text = toml_text(data)
    except (TypeError, ValueError):  # a value TOML cannot hold (e.g. an integer beyond int64)
        return
    path.write_text(text)
    _load_and_design(path, tmp_path)


@pytest.mark.parametrize(("table", "why"), [
    ({"fine": {"K_af_N_per_V": 0.1}}, "unstable"),  # at 1 N/V the delayed loop has no crossover at all
    ({"fine": {"m_lens_kg": 2.35e-5, "K_af_N_per_V": 1.0}}, "no crossover"),
    ({"fine": {"k_N_per_m": 0.0}}, "no steady state"),
])
def test_parameters_no_design_can_be_made_from_are_a_config_error(tmp_path, table, why):
    params = RIG.updated(table)  # each value in range, and consistent with the others
    with pytest.raises(ConfigError, match=why) as e:
        _context(params, tmp_path).make_design()
    assert str(e.value).startswith("models/dsa.xml: the controllers cannot be designed from fine.")
    assert "\n" not in str(e.value)


def test_a_fast_coil_lag_is_designed_from():
    """tau_coil_s = 1e-7 s was refused here as "no crossover": python-control lost the 1 kHz
    crossover its loop has (tests/test_design_failures.py)."""
    _context(RIG.updated({"fine": {"tau_coil_s": 1e-7}}), None).make_design()
