"""Property-based tests (hypothesis) of the scenario loader and the --set parser.

Whatever the text, the document or the override, the loader gives either a valid Scenario
(whose invariants hold) or a one-line ScenarioError: never another exception.
"""
from __future__ import annotations

import math
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hil.drives
import hil.scenario as sc
from hil.errors import ScenarioError
from hil.reference import REF_LIMIT, reference_profile, reference_raw

FIXTURES = Path(__file__).parent / "scenario_fixtures"
SRM_TEXT = (FIXTURES / "srm-basic.toml").read_text()
SYNRM_TEXT = (FIXTURES / "synrm-minimal.toml").read_text()
SRM_DOC = tomllib.loads(SRM_TEXT)

FAKE_FIRMWARES = {
    "fake-srm": types.SimpleNamespace(defaults={"k_p": 900.0, "n_advance": 3, "use_advance": True,
                                                "variant": "pi2d", "gains": [1.0]}, motor_kind="srm"),
    "fake-synrm": types.SimpleNamespace(defaults={"threshold": 0.8}, motor_kind="synrm"),
}


def fake_firmware_for(name):
    if name not in FAKE_FIRMWARES:
        raise ValueError(f"firmware.name: unknown firmware {name!r}")
    return FAKE_FIRMWARES[name]


@pytest.fixture(scope="module", autouse=True)
def fake_firmwares():
    # module scope: hypothesis re-runs a test body many times under one fixture instance
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(hil.drives, "firmware_for", fake_firmware_for)
        yield


SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def outcome(make):
    """Run `make()`; return the Scenario or the ScenarioError. Anything else fails the test."""
    try:
        return make()
    except ScenarioError as err:
        message = str(err)
        assert message and "\n" not in message
        return err


def check_invariants(s: sc.Scenario) -> None:
    """What validation promises about any Scenario it lets through."""
    scen = s.section("scenario")
    assert scen["duration"] > 0 and scen["tick"] > 0
    assert abs(1e-3 / s.tick - round(1e-3 / s.tick)) <= 1e-9
    assert 1 <= s.ticks < 2**32
    motor = s.section("motor")
    if motor["kind"] == "srm":
        assert 0 < motor["l1"] < motor["l0"] and motor["r"] > 0 and motor["n_r"] >= 2
        assert s.section("converter")["kind"] == "asymmetric_bridge"
    else:
        assert 0 < motor["l_q"] < motor["l_d"] and motor["p0"] % 2 == 0
        assert s.section("converter")["kind"] == "two_level"
    assert s.section("mechanics")["j"] > 0 and s.section("converter")["v_dc"] > 0
    lines = s.section("sensors")["encoder_lines"]
    assert lines & (lines - 1) == 0 and 4 * lines <= 2**16
    load = s.section("load")
    assert len(load["step_times"]) == len(load["step_values"])
    assert all(b > a for a, b in zip(load["step_times"], load["step_times"][1:]))
    for section in sc.SECTION_ORDER:
        assert isinstance(s.section(section), dict)
    # the host can build and send its reference for a short stretch of the run
    profile = reference_profile(s.section("reference"), min(s.duration, 0.05))
    assert np.all(np.isfinite(profile)) and np.all(np.abs(profile) <= REF_LIMIT)
    reference_raw(profile)


# --- text ----------------------------------------------------------------------------

@SETTINGS
@given(st.text(max_size=300))
def test_random_text_gives_a_scenario_error_or_a_scenario(text):
    result = outcome(lambda: sc.scenario_from_text(text, name="fuzz"))
    if isinstance(result, sc.Scenario):
        check_invariants(result)


TOML_PIECES = st.sampled_from(["[", "]", "=", '"', "'", "\n", "#", ",", "{", "}", ".",
                               "[[", "]]", "1", "-", "e", "inf", "nan", "true", " ", "\\",
                               "0x", "1979-05-27", "[motor]", "l1 = 0.04\n", "x = 1\n"])


@SETTINGS
@given(base=st.sampled_from([SRM_TEXT, SYNRM_TEXT]),
       edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 5), TOML_PIECES), min_size=1, max_size=6))
def test_malformed_toml_gives_a_scenario_error_or_a_scenario(base, edits):
    text = base
    for where, cut, piece in edits:  # cut `cut` characters at a spot and insert a piece
        i = int(where * len(text))
        text = text[:i] + piece + text[i + cut:]
    result = outcome(lambda: sc.scenario_from_text(text, name="fuzz"))
    if isinstance(result, sc.Scenario):
        check_invariants(result)


# --- documents -----------------------------------------------------------------------

scalars = (st.integers(min_value=-(2**70), max_value=2**70)
           | st.floats(allow_nan=True, allow_infinity=True)
           | st.booleans()
           | st.text(max_size=12)
           | st.sampled_from(["srm", "synrm", "average", "switching", "two_level",
                              "asymmetric_bridge", "fake-srm", "fake-synrm", "sine", "steps",
                              "locked", "driven", "position"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=8)
# small, plausible numbers, so that many mutated documents stay valid and reach deep checks
plausible = (st.floats(min_value=-1.0, max_value=3.0) | st.integers(min_value=-2, max_value=70000)
             | st.sampled_from([1e-4, 5e-5, 3e-5, 1e-3, 0.03, 0.02, 0.04]))

SECTION_KEYS = [(section, key) for section, keys in SRM_DOC.items() for key in keys] + [
    ("sensors", "adc_noise"), ("mechanics", "theta0"), ("reference", "initial"),
    ("reference", "amplitude"), ("firmware", "gains"), ("faults", "drop"), ("plant", "x")]


@SETTINGS
@given(changes=st.lists(st.tuples(st.sampled_from(SECTION_KEYS), values | plausible), min_size=1, max_size=4),
       drops=st.lists(st.sampled_from(SECTION_KEYS), max_size=2))
def test_mutated_documents_give_a_scenario_error_or_a_valid_scenario(changes, drops):
    doc = tomllib.loads(SRM_TEXT)
    for (section, key), value in changes:
        doc.setdefault(section, {})[key] = value
    for section, key in drops:
        doc.get(section, {}).pop(key, None)
    result = outcome(lambda: sc.scenario_from_dict(doc, name="fuzz"))
    if isinstance(result, sc.Scenario):
        check_invariants(result)


# --- --set ---------------------------------------------------------------------------

@SETTINGS
@given(st.text(max_size=60))
def test_random_set_strings_give_a_scenario_error_or_a_triple(text):
    result = outcome(lambda: sc.parse_set(text))
    if not isinstance(result, ScenarioError):
        section, key, _ = result
        assert section and key and "." not in section + key


set_texts = st.builds(lambda section_key, value: f"{section_key[0]}.{section_key[1]}={value}",
                      st.sampled_from(SECTION_KEYS),
                      st.text(max_size=20) | st.floats().map(repr) | st.integers().map(str)
                      | st.sampled_from(["[1.0,2.0]", "[]", "true", "switching", '"x"', "0.5",
                                         "[1.2, 1.1]", "{a = 1}", "1e-4", "3e-5"]))


@SETTINGS
@given(st.lists(st.one_of(set_texts, set_texts, set_texts, st.text(max_size=30)), min_size=1, max_size=3))
def test_random_overrides_give_a_scenario_error_or_a_valid_scenario(overrides):
    result = outcome(lambda: sc.scenario_from_text(SRM_TEXT, name="fuzz", overrides=overrides))
    if isinstance(result, sc.Scenario):
        check_invariants(result)
        assert result.overrides == tuple(overrides)


toml_values = st.recursive(
    st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False)
    | st.booleans()
    | st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs", "Cc"]), max_size=10),
    lambda inner: st.lists(inner, max_size=4), max_leaves=6)


def toml_literal(value) -> str:
    """A TOML literal of `value` (written by hand: the standard library only reads TOML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(toml_literal(v) for v in value) + "]"


@SETTINGS
@given(section=st.from_regex(r"[a-z_][a-z0-9_]{0,8}", fullmatch=True),
       key=st.from_regex(r"[a-z_][a-z0-9_]{0,8}", fullmatch=True), value=toml_values)
def test_set_round_trips_any_toml_value_with_its_type(section, key, value):
    parsed = sc.parse_set(f"{section}.{key}={toml_literal(value)}")
    assert parsed == (section, key, value)
    assert type(parsed[2]) is type(value)


@SETTINGS
@given(duration=st.floats(min_value=1e-4, max_value=100.0), divisor=st.integers(1, 100))
def test_durations_and_ticks_that_fit_give_their_tick_count(duration, divisor):
    tick = 1e-3 / divisor  # [s] always divides the 1 ms loop
    ticks = max(1, round(duration / tick))
    whole = ticks * tick  # [s] a duration that is a whole number of ticks
    s = sc.scenario_from_text(SRM_TEXT, name="fuzz",
                              overrides=[f"scenario.tick={tick!r}", f"scenario.duration={whole!r}"])
    assert s.ticks == ticks and s.tick == tick
