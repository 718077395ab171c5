"""The scenario-file table (SCENARIO_KEYS) is what the reader checks and the manual prints."""

import math
import tomllib

import pytest

from mwip.errors import ScenarioFileError
from mwip.sim.protocol import SCENARIO_KEYS, SCENARIO_TABLES, key_default, protocol_from_dict

SCALARS = [k for k in SCENARIO_KEYS if k.kind in ("float", "int") and k.table not in ("push",)]


def _file(key, value) -> dict:
    data: dict = {key.table: {key.key: value}}
    if key.table in ("motor", "imu", "estimator"):
        data["protocol"] = {"robot": "reference-gearmotor"}
    return data


def _default_value(key):
    text = key_default(key)
    return tomllib.loads(f"v = {text.strip('`')}")["v"]


@pytest.mark.parametrize("key", SCALARS, ids=lambda k: f"{k.table}.{k.key}")
def test_each_stated_bound_is_the_readers(key):
    if key.lo is not None:
        outside = key.lo if key.lo_open else key.lo - max(1.0, abs(key.lo))
        with pytest.raises(ScenarioFileError, match=key.key.split("_")[0]):
            protocol_from_dict(_file(key, key.python_type(outside)))
    if key.hi is not None and math.isfinite(key.hi):
        outside = key.hi if key.hi_open else key.hi * 1.5 + 1
        with pytest.raises(ScenarioFileError):
            protocol_from_dict(_file(key, key.python_type(outside)))


@pytest.mark.parametrize("key", [k for k in SCENARIO_KEYS if key_default(k).startswith("``")],
                         ids=lambda k: f"{k.table}.{k.key}")  # fmt: skip
def test_each_stated_default_is_accepted_and_changes_nothing(key):
    if key.table in ("motor", "imu", "estimator"):
        return  # the defaults of a table without a preset: accepted when read alone
    base = protocol_from_dict({})
    assert protocol_from_dict(_file(key, _default_value(key))) == base


@pytest.mark.parametrize("key", [k for k in SCENARIO_KEYS if k.choices],
                         ids=lambda k: f"{k.table}.{k.key}")  # fmt: skip
def test_each_stated_choice_is_read_and_others_are_refused(key):
    for choice in key.choices:
        protocol_from_dict(_file(key, choice))
    with pytest.raises(ScenarioFileError, match=key.key):
        protocol_from_dict(_file(key, "no-such-choice"))


def test_every_table_and_key_of_the_table_is_read_and_no_other():
    assert {k.table for k in SCENARIO_KEYS} <= set(SCENARIO_TABLES)
    with pytest.raises(ScenarioFileError, match="unknown"):
        protocol_from_dict({"no_such_table": {}})
    for table in {k.table for k in SCENARIO_KEYS} - {"push"}:
        data = _file(next(k for k in SCENARIO_KEYS if k.table == table), None)
        data[table] = {"no_such_key": 1.0}
        with pytest.raises(ScenarioFileError, match="no_such_key"):
            protocol_from_dict(data)
