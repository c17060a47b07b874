"""The shipped scenarios (hil/scenarios/*.toml) load with the real firmware registry.

These files are written by the drive engineers; this test is the loader's promise that
each one is valid as shipped, that `hil scenarios` lists it with a description, and that
the host can build its reference profile.
"""
from __future__ import annotations

import numpy as np
import pytest

import hil.scenario as sc
from hil.reference import REF_LIMIT, reference_profile, reference_raw

SHIPPED = sc.list_scenarios()


def test_list_scenarios_matches_the_files():
    files = sorted(p.name[:-5] for p in sc._shipped_dir().iterdir()
                   if p.name.endswith(".toml") and not p.name.startswith("_"))
    assert [name for name, _ in SHIPPED] == files


@pytest.mark.parametrize("name, description", SHIPPED, ids=[n for n, _ in SHIPPED])
def test_shipped_scenario_is_valid(name, description):
    s = sc.load_scenario(name)
    assert description and s.description == description
    assert s.name == name  # scenario.name is the file's stem: `hil run NAME` finds it
    assert s.ticks == round(s.duration / s.tick) >= 1
    profile = reference_profile(s.section("reference"), s.duration)
    assert profile.shape == (round(s.duration / 1e-3),)
    assert np.all(np.abs(profile) <= REF_LIMIT)
    raw = reference_raw(profile)
    assert np.all(np.abs(raw.astype(np.int64)) < 2**31 - 1)  # no value saturated
