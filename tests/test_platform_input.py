"""Platform file typos and non-integers are one-line InputErrors."""

from __future__ import annotations

import copy
import math

import pytest

from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLATFORM_FILE
from hilrt.tools.design.platform import parse_platform

BASE = load_yaml_mapping(PLATFORM_FILE)


@pytest.mark.parametrize("value", ["six", math.nan, math.inf, 6.5, True, None, [6]])
def test_leg_count_must_be_the_integer_6(value):
    data = copy.deepcopy(BASE)
    data["legs"]["count"] = value
    with pytest.raises(InputError) as err:
        parse_platform(data, "p.yaml")
    assert err.value.field == "legs.count" and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("section", "key"),
    [(None, "geometri"), ("legs", "stifness_n_per_m"), ("actuator", "curent_limit_a")],
)
def test_unknown_keys_are_refused(section, key):
    data = copy.deepcopy(BASE)
    (data if section is None else data[section])[key] = 1.0
    with pytest.raises(InputError, match="unknown key") as err:
        parse_platform(data, "p.yaml")
    assert err.value.field == (key if section is None else f"{section}.{key}")


def test_the_shipped_platform_has_no_unknown_key():
    assert parse_platform(copy.deepcopy(BASE), "p.yaml").leg_length_m > 0
