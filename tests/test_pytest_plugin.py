"""hil.pytest_plugin: registered by installing hil; catches real regressions;
measures a user's own ISR, prints the summary table and writes the JUnit XML.

The regressions are the shipped SRM current ISR with one thing added: a float64 path, an
allocation, an object-mode call (a numba.objmode block, and the whole ISR in object mode),
or a slow pure path taken on some inputs; each fails the purity check or its 20 us budget
with a message naming the ISR and, for the budget, the figures and the longest input. An
ISR slow only on its first (cold) calls fits its budget; slow on every call, it fails.
The user-ISR test runs an inner pytest session (pytester) on the README's example file.
"""
import importlib.metadata
import xml.etree.ElementTree as ET
from pathlib import Path

import numba
import numpy as np
import pytest
from numba import njit

import firmware.srm as srm
from firmware.clock import monotonic_ns
from firmware.isr import IsrSpec
from firmware.scheduler import COLD_CALLS
from hil.scenario import load_scenario

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.filterwarnings("ignore::numba.NumbaWarning")  # the objmode variant

JIT = dict(cache=True, nogil=True, error_model="numpy")
current_isr = srm.current_isr


def spec(name, fn):  # built directly, so these bad ISRs never enter the registry
    return IsrSpec(f"test.{name}", 100e-6, 20e-6, "float32", fn)


@njit(**JIT)
def with_float64(inputs, state, params, outputs):
    current_isr(inputs, state, params, outputs)
    s = state[0]
    s.w_est = s.w_est * 0.999  # float32 * a Python float: float64


@njit(**JIT)
def with_allocation(inputs, state, params, outputs):
    current_isr(inputs, state, params, outputs)
    buf = np.zeros(3, dtype=np.int32)  # a heap allocation per call
    buf[0] = outputs[0].cmp[0]
    outputs[0].cmp[1] = buf[0]


def _log(x):
    return x


@njit(nogil=True, error_model="numpy")
def with_objmode_call(inputs, state, params, outputs):
    current_isr(inputs, state, params, outputs)
    with numba.objmode(y="int64"):
        y = _log(1)
    outputs[0].fault_code += y - 1


@njit(**JIT)
def with_slow_path(inputs, state, params, outputs):
    """Pure float32, but a 60,000-step loop on ticks where adc[0] is high."""
    current_isr(inputs, state, params, outputs)
    if inputs[0].adc[0] > 3000:
        x = state[0].w_est
        for _ in range(60_000):
            x = x * np.float32(0.99999) + np.float32(1e-6)
        state[0].w_est = x


COUNTER = np.dtype([("calls", np.int64), ("slow_calls", np.int64)])


@njit(**JIT)
def with_slow_first_calls(inputs, state, params, outputs):
    """A 100 us busy wait on its first `slow_calls` calls (counted in params, which a
    measurement does not restore): a cold start made slow on purpose, or, with many, a
    slow ISR."""
    p = params[0]
    p.calls += 1
    if p.calls <= p.slow_calls:
        t0 = monotonic_ns()
        while monotonic_ns() - t0 < 100_000:
            pass
    outputs[0].cmp[0] = inputs[0].adc[0]


@pytest.fixture(scope="module")
def memory():
    sc = load_scenario("srm-loria")
    _, state, params, outputs, *_ = srm.FIRMWARE.new_memory(sc.section("firmware"), sc.board_config)
    return state, params, outputs


def vectors(n=400, high_at=(137,)):
    adc = np.full((n, 4), 2048, dtype=np.int32)
    adc[:, 3] = 2458  # [code] about 300 V
    for k in high_at:
        adc[k, 0] = 3500
    return {"adc": adc, "cmd_enable": np.ones(n, dtype=np.int32), "cmd_ref": np.full(n, 1_000_000)}


def test_plugin_is_registered_by_installing_hil(request):
    eps = importlib.metadata.entry_points(group="pytest11")
    assert any(ep.name == "hil_timing" and ep.value == "hil.pytest_plugin" for ep in eps)
    assert request.config.pluginmanager.has_plugin("hil_timing")


def test_shipped_isr_passes_where_regressions_fail(isr_timing, memory):
    m = isr_timing.check(current_isr, vectors(), *memory)
    assert m.percentile_ns(99) < 20e3


@pytest.mark.parametrize("fn,expected", [
    (with_float64, "double-precision operation"),
    (with_allocation, "heap allocation"),
    (with_objmode_call, "call(s) into the Python interpreter"),
    (numba.jit(forceobj=True)(current_isr.py_func), "compiled in object mode"),
])
def test_purity_regressions_fail_clearly(isr_timing, memory, fn, expected):
    name = getattr(fn, "py_func", fn).__name__
    with pytest.raises(AssertionError) as err:
        isr_timing.check(spec(name, fn), vectors(), *memory)
    msg = str(err.value)
    assert expected in msg and f"test.{name}" in msg


def test_slow_path_regression_fails_its_budget_with_the_input(isr_timing, memory):
    v = vectors(n=200, high_at=range(40, 200, 40))  # 4 slow calls in 200: 2 % > 1 %
    with pytest.raises(AssertionError) as err:
        isr_timing.check(spec("with_slow_path", with_slow_path), v, *memory, repeats=2)
    msg = str(err.value)
    assert msg.startswith("ISR test.with_slow_path over budget: p99 ")
    assert "> budget 20.000 us (host time)" in msg
    assert "p50" in msg and "p99.9" in msg and "max" in msg
    worst_line = next(line for line in msg.splitlines() if "longest input" in line)
    assert "adc=[3500 2048 2048 2458]" in worst_line  # the input that takes the slow path
    assert any(f"tick {k}:" in worst_line for k in range(40, 200, 40))
    # the same ISR without the slow inputs fits: the budget is about the inputs
    assert isr_timing.check(spec("with_slow_path", with_slow_path), vectors(high_at=()), *memory)


def test_cold_first_calls_do_not_fail_a_budget_but_a_slow_isr_does(isr_timing):
    """The measurement's warm-up makes at least COLD_CALLS calls: an ISR slow only on its
    first calls fits its budget even at the longest call, one slow on every call fails."""
    one = {"adc": np.full((1, 4), 2048, dtype=np.int32)}  # one vector: warm-up passes of one call

    def memory(slow_calls):
        params = np.zeros(1, dtype=COUNTER)
        params[0]["slow_calls"] = slow_calls
        return np.zeros(1, dtype=COUNTER), params

    isr = spec("with_slow_first_calls", with_slow_first_calls)
    m = isr_timing.check(isr, one, *memory(COLD_CALLS), percentile=100.0, purity=False)
    assert m.percentile_ns(100) < 20e3
    with pytest.raises(AssertionError, match="over budget: p100 "):
        isr_timing.check(isr, one, *memory(10**6), percentile=100.0, purity=False, repeats=2)


def test_budget_in_target_time(isr_timing, memory):
    m = isr_timing.measure(current_isr, vectors(), *memory, host_to_target=1e4)
    with pytest.raises(AssertionError, match=r"target time \(host x 10000\)"):
        m.check_budget(20e-6, 99.0, in_target_time=True)
    assert m.check_budget(20e-6, 99.0) < 20e3  # the same figures fit in host time


def test_bad_arguments_are_one_line_errors(isr_timing, memory):
    with pytest.raises(ValueError, match="unknown input register 'adcs'"):
        isr_timing.measure(current_isr, {"adcs": [1]}, *memory)
    with pytest.raises(ValueError, match="pass period= and budget="):
        isr_timing.measure(njit(lambda i, s, p, o: None), vectors(), *memory)
    with pytest.raises(ValueError, match="not an ISR"):
        isr_timing.measure(len, vectors(), *memory)


README_EXAMPLE = (Path(__file__).resolve().parents[1] / "README.md")


def example_test_file() -> str:
    """The complete example test of the README's ISR timing section, as a user copies it."""
    text = README_EXAMPLE.read_text()
    start = text.index("```python\n# test_my_isr.py") + len("```python\n")
    return text[start:text.index("```", start)]


def test_users_own_isr_summary_table_and_junit_xml(pytester):
    pytester.makepyfile(test_my_isr=example_test_file())
    xml_path = pytester.path / "junit.xml"
    result = pytester.runpytest("-p", "no:cacheprovider", f"--junitxml={xml_path}")
    result.assert_outcomes(passed=3, failed=1)
    out = result.stdout.str()
    # the summary table: one row per measured ISR, with its verdict
    assert "hil ISR timing" in out
    assert any("my.current" in line and " ok " in line for line in out.splitlines())
    assert any("my.current" in line and "over budget" in line for line in out.splitlines())
    # the deliberately tight budget's failure gives the figures and the longest input
    assert "ISR my.current over budget: p99.9" in out and "longest input" in out
    # JUnit XML: per-test properties, and testsuite properties for the session
    root = ET.parse(xml_path).getroot()
    cases = {c.get("name"): c for c in root.iter("testcase")}
    props = {p.get("name"): p.get("value") for p in cases["test_my_current_isr_budget"].iter("property")}
    assert float(props["isr.my.current.p99_ns"]) > 0 and props["isr.my.current.verdict"] == "ok"
    assert float(props["isr.my.current.budget_ns"]) == 20_000
    suite_props = {p.get("name") for p in root.find("testsuite").find("properties").iter("property")}
    assert "isr.my.current.p99_ns" in suite_props
