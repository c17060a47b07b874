"""hil.timing: the run's ISR statistics, the overrun policy, and ISR inputs from a trace.

- isr_statistics on a timing record filled with known durations: exact percentiles,
  mean, load, worst tick, overruns, target-time figures.
- OverrunPolicy on a fake firmware side: count, grace (start-up overruns excused), stop
  (NodeError naming the ISR, the tick and the policy); bad settings refused.
- Inputs from a recorded trace: an in-process run's trace.log gives, per ISR,
  the inputs and the state of every call; replaying a recorded fast-ISR call from its
  state reproduces the GateCommand the run sent, and the trace-based measurement of
  the SRM current ISR around its worst tick fits its budget.
- report.json's isr_timing of a run holds every figure for every ISR.
- Cold calls: a record's first calls are shown apart (not min, max, overruns, percentiles);
  a run whose first call is slow on purpose reports it cold, and a later slow call as an
  overrun, in the Python and the compiled in-process loops.
"""
import numpy as np
import pytest

import firmware.srm as srm
import slow_firmware
from firmware.scheduler import COLD_CALLS, T_OVERRUNS, new_timing, record_call
from hil.errors import NodeError, ScenarioError
from hil.nodes.inprocess import run
from hil.report import build_report
from hil.scenario import load_scenario
from hil.overrun import OverrunPolicy
from hil.timing import (isr_statistics, measure_isr, summary_lines,
                        vectors_from_frames, vectors_from_trace)

SPECS = srm.FIRMWARE.isrs  # srm.current (100 us, budget 20 us), srm.speed (1 ms, 200 us)


def test_statistics_of_known_durations():
    timing = new_timing([20_000, 200_000])
    durations = np.arange(1, 1001) * 100  # 100 ns .. 100 us, one call per tick
    for k, ns in enumerate(durations):
        record_call(timing, 0, int(ns), k)
    stats = isr_statistics(timing, SPECS, host_to_target=3.0)
    s = stats[0]
    assert s["calls"] == 1000 and s["min_ns"] == 100 and s["max_ns"] == 100_000
    assert s["mean_ns"] == pytest.approx(durations.mean())
    assert s["worst_tick"] == 999
    assert s["overruns"] == int((durations > 20_000).sum()) == 800
    assert s["p50_ns"] == pytest.approx(50_000, rel=0.012)  # log bins above 4 us: 1.1 %
    assert s["p99_ns"] == pytest.approx(99_000, rel=0.012)
    assert s["load"] == pytest.approx(durations.mean() / 100_000)
    assert s["target"]["mean_ns"] == pytest.approx(3 * s["mean_ns"])
    assert s["target"]["fits_period"] is False  # 3 x 100 us > 100 us
    assert sum(s["histogram"]["counts"]) == 1000
    assert stats[1]["calls"] == 0 and np.isnan(stats[1]["mean_ns"])
    lines = summary_lines({"isrs": stats, "measurement_overhead": {"mean_ns": 25.0, "min_ns": 20.0}})
    assert "p99.9" in lines[0] and "(tick 999)" in lines[0] and "overruns 800" in lines[0]
    assert "target x3" in lines[0] and "no calls" in lines[1] and "25 ns" in lines[2]


def test_cold_calls_are_shown_apart_from_the_figures():
    timing = new_timing([20_000, 200_000], cold_calls=2)
    durations = [40_000, 25_000] + [1_000] * 997 + [60_000]  # two cold calls, one overrun
    for k, ns in enumerate(durations):
        record_call(timing, 0, ns, k)
    s = isr_statistics(timing, SPECS)[0]
    assert s["calls"] == 1000 and sum(s["histogram"]["counts"]) == 1000
    assert s["cold_calls"] == 2 and s["cold_ns"] == [40_000, 25_000] and s["cold_max_ns"] == 40_000
    assert s["overruns"] == 1 and s["worst_tick"] == 999 and s["max_ns"] == 60_000
    assert s["min_ns"] == 1_000 and s["mean_ns"] == pytest.approx((997 * 1_000 + 60_000) / 998)
    # of the 998 warm calls, the overrun its top 0.1 % (with the cold ones: the 40 us one)
    assert s["p99_9_ns"] == pytest.approx(60_000, rel=0.011) and s["p99_ns"] == 1_000
    line = summary_lines({"isrs": [s]})[0]
    assert "overruns 1 " in line and "first 2 calls cold: 40.0, 25.0 us" in line


@pytest.mark.parametrize("runner", ["python", "compiled"])
def test_a_slow_first_call_is_cold_and_a_slow_later_call_an_overrun(runner):
    """A run of a firmware whose first current-ISR call is slow on purpose (1 ms at tick
    0, tests/slow_firmware.py COLD_START) and once more at a later tick: the first is a
    cold call, the later one the run's only overrun (the machine may preempt more)."""
    from hil.nodes.batch import run_batch

    scenario = load_scenario("srm-loria", ['firmware.name="slow_firmware:COLD_START"',
                                           "scenario.duration=0.01"])
    result = (run if runner == "python" else run_batch)(scenario)
    report = build_report(result, {"run": {"mode": runner}})
    s = report["isr_timing"]["isrs"][0]
    assert s["name"] == "test.cold_start_current" and s["calls"] == result.ticks == 100
    assert s["cold_calls"] == COLD_CALLS and s["cold_ns"][0] >= slow_firmware.COLD_SLOW_NS
    assert s["max_ns"] >= slow_firmware.COLD_SLOW_NS and s["overruns"] >= 1  # the later call
    assert sum(s["histogram"]["counts"]) == 100
    # re-run, the later slow call is slow again: its own work, an overrun of the firmware
    late = s["reruns"]["ticks"].index(slow_firmware.LATE_SLOW_TICK)
    assert s["reruns"]["fastest_ns"][late] >= slow_firmware.COLD_SLOW_NS
    assert s["overruns"] + s["interrupted"] == s["over_budget"]


def test_a_bus_run_is_rechecked_from_its_senders_frame_logs(tmp_path):
    """A local-bus run's over-budget calls are re-run from the frames its firmware heard,
    merged from the host's and the plant's frame logs: those of its trace, in its order."""
    from hil.nodes.recorder import firmware_input_frames
    from hil.report import write_outputs
    from hil.run import PARTS, RunOptions, run_on_bus
    from hil.wire import frames
    from hil.wire.trace import read_trace

    scenario = load_scenario("srm-loria", ["scenario.duration=0.05"])
    result, facts = run_on_bus(scenario, tmp_path, RunOptions(bus="local", say=lambda *a: None))
    log = firmware_input_frames(tmp_path / PARTS)
    heard = (frames.DRIVE_COMMAND_ID, frames.PLANT_SAMPLE_ID)
    traced = [(m.arbitration_id, bytes(m.data)) for m in read_trace(tmp_path / "trace.log")
              if m.arbitration_id in heard]
    assert log.pairs_of(heard) == traced and len(log) == 500 + 50
    record_call(result.timing, 0, 250_000, 321)  # a preempted call, by hand
    s = write_outputs(result, tmp_path, facts, plot=False)["isr_timing"]["isrs"][0]
    assert 321 in s["reruns"]["ticks"] and s["interrupted"] >= 1
    assert s["overruns"] == s["over_budget"] - s["interrupted"]


def test_over_budget_calls_that_re_run_within_budget_were_the_hosts():
    """Three calls of a run's record made over budget by hand, as a preempted call is (the
    host's time, not the ISR's): replayed from the run's frames and re-run, each fits its
    budget, so they are counted as interrupted, and the run has no overrun."""
    scenario = load_scenario("srm-loria", ["scenario.duration=0.05"])
    result = run(scenario)
    clean = build_report(result)["isr_timing"]["isrs"]  # the host may have interrupted some
    preempted = {0: [120, 121, 377], 1: [200]}  # the speed ISR runs on ticks 0, 10, 20, ...
    for isr, ticks in preempted.items():
        for k in ticks:
            record_call(result.timing, isr, 250_000, k)  # [ns] 250 us: a preemption's length
    report = build_report(result)
    for isr, ticks in preempted.items():
        s = report["isr_timing"]["isrs"][isr]
        was = clean[isr]["over_budget"]
        assert s["over_budget"] == was + len(ticks)
        assert set(ticks) <= set(s["reruns"]["ticks"])
        assert s["interrupted"] >= (clean[isr]["interrupted"] or 0) + len(ticks)
        assert s["overruns"] == s["over_budget"] - s["interrupted"]
        for k, ns in zip(s["reruns"]["ticks"], s["reruns"]["fastest_ns"]):
            if k in ticks:
                assert 0 < ns <= s["budget_ns"]
    line = "\n".join(summary_lines(report["isr_timing"]))
    assert "over budget that the host interrupted: re-run" in line


def test_the_recheck_replays_compiled_between_the_ticks_it_re_runs(monkeypatch):
    """The replay of a recheck runs the stretches between the ticks it re-runs in one
    compiled call each, and only the re-run ticks through FirmwareSide.plant_sample;
    without a compiled replay for the firmware (FirmwareStep.unsupported) every tick
    goes through plant_sample. Each re-run tick finds the same input registers and
    state both ways, the calls made over budget by hand re-run within budget, and the
    replay stops after the last of them."""
    from hil.nodes.compiled_steps import FirmwareStep
    from hil.nodes.firmware_side import FirmwareSide
    from hil.overrun_check import _RerunningTick, recheck

    python_ticks, found_at = [], {}
    plant_sample, rerun = FirmwareSide.plant_sample, _RerunningTick.rerun

    def counted(side, data):
        k, sent = plant_sample(side, data)
        python_ticks.append(k)
        return k, sent

    def seen(self, k, inputs, state, *rest):
        found_at.setdefault(k, []).append((inputs.copy(), state.copy()))
        rerun(self, k, inputs, state, *rest)

    monkeypatch.setattr(FirmwareSide, "plant_sample", counted)
    monkeypatch.setattr(_RerunningTick, "rerun", seen)
    scenario = load_scenario("srm-loria", ["scenario.duration=0.05"])
    result = run(scenario)
    result.timing[:, T_OVERRUNS] = 0  # only the hand-made calls, at known ticks
    for isr, k in ((0, 7), (0, 260), (1, 300)):
        record_call(result.timing, isr, 250_000, k)
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(FirmwareStep, "unsupported",
                                staticmethod(lambda side, newest_only=False: "not in this test"))
        python_ticks.clear()
        found = recheck(scenario, result.timing, result.isr_specs, result.frames)
        assert [f["rerun_ticks"] for f in found] == [[7, 260], [300]]
        assert [f["interrupted"] for f in found] == [2, 1] and [f["overruns"] for f in found] == [0, 0]
        assert python_ticks == ([7, 260, 300] if compiled else list(range(301)))
    assert sorted(found_at) == [7, 260, 300]
    for pair in found_at.values():
        for a, b in zip(*pair):  # field by field (an aligned record's padding is not state)
            for name in a.dtype.names:
                assert a[name].tobytes() == b[name].tobytes(), name


class FakeSide:
    def __init__(self):
        self.timing = new_timing([20_000, 200_000])


def overrun(side, k, isr=0, ns=50_000):
    record_call(side.timing, isr, ns, k)


def test_count_policy_counts_every_overrun():
    side, policy = FakeSide(), OverrunPolicy(SPECS, "count", grace_ticks=100)
    for k in range(10):
        if k in (2, 7):
            overrun(side, k)
        policy(k, side)
    d = policy.as_dict()
    assert d["grace_ticks"] == 0  # no grace under "count"
    assert d["overruns_counted"] == {"srm.current": 2, "srm.speed": 0}
    assert d["first_counted_tick"] == 2 and d["stopped_at_tick"] is None


def test_grace_policy_excuses_start_up_overruns():
    side, policy = FakeSide(), OverrunPolicy(SPECS, "grace", grace_ticks=5)
    for k in range(10):
        if k in (0, 1, 4, 8):
            overrun(side, k)
        policy(k, side)
    d = policy.as_dict()
    assert d["overruns_in_grace"]["srm.current"] == 3
    assert d["overruns_counted"]["srm.current"] == 1 and d["first_counted_tick"] == 8
    assert int(side.timing[0, T_OVERRUNS]) == 4  # the record itself still holds them all


def test_stop_policy_stops_at_first_overrun_after_grace():
    side, policy = FakeSide(), OverrunPolicy(SPECS, "stop", grace_ticks=3)
    overrun(side, 1, isr=1, ns=300_000)
    policy(1, side)  # in grace: no stop
    policy(2, side)
    overrun(side, 6, isr=1, ns=250_000)
    with pytest.raises(NodeError) as err:
        policy(6, side)
    msg = str(err.value)
    assert "ISR srm.speed overran its budget of 200 us at tick 6" in msg
    assert "300.0 us, at tick 1" in msg and "overrun_policy = 'stop'" in msg and "\n" not in msg
    assert policy.as_dict()["stopped_at_tick"] == 6


def test_bad_policy_settings_are_refused():
    with pytest.raises(ValueError, match="overrun_policy must be one of count, grace, stop"):
        OverrunPolicy(SPECS, "ignore")
    with pytest.raises(ScenarioError, match="overrun_policy"):
        load_scenario("srm-loria", ['timing.overrun_policy="sometimes"'])
    with pytest.raises(ScenarioError, match="grace_ticks"):
        load_scenario("srm-loria", ["timing.grace_ticks=-1"])
    sc = load_scenario("srm-loria", ['timing.overrun_policy="grace"', "timing.grace_ticks=50"])
    assert sc.section("timing")["grace_ticks"] == 50


@pytest.fixture(scope="module")
def srm_run(tmp_path_factory):
    scenario = load_scenario("srm-loria", ["scenario.duration=0.15"])
    result = run(scenario)
    out = tmp_path_factory.mktemp("srm-trace")
    result.frames.write_trace(out, scenario.tick)
    return scenario, result, out / "trace.log"


def test_inputs_from_a_recorded_trace(srm_run, isr_timing):
    scenario, result, trace = srm_run
    vectors = vectors_from_trace(trace, scenario)
    fast, slow = vectors["srm.current"], vectors["srm.speed"]
    assert len(fast) == result.ticks == 1500 and len(slow) == 150
    assert np.array_equal(fast.ticks, np.arange(1500)) and np.array_equal(slow.ticks, np.arange(0, 1500, 10))
    # the same vectors as from the run's own frames: the trace file loses nothing
    direct = vectors_from_frames(scenario, ((c, p) for _, c, p in result.frames.rows()))
    assert np.array_equal(direct["srm.current"].inputs, fast.inputs)
    assert np.array_equal(direct["srm.current"].states, fast.states)
    # the recorded registers are the PlantSample's codes of the trace
    _, samples = result.frames.of_id(0x020)
    adc_ia = samples[:, 4].astype(np.int32) | (samples[:, 5].astype(np.int32) << 8)
    assert np.array_equal(fast.inputs["adc"][:, 0], adc_ia)
    # the recorded state is the one the call found: replaying call k from its recorded
    # inputs, state and outputs gives the compare values and mode of the run's GateCommand(k)
    _, state, params, outputs, *_ = srm.FIRMWARE.new_memory(scenario.section("firmware"), scenario.board_config)
    _, gates = result.frames.of_id(0x010)
    for k in (1, 333, 1234):
        ins, st, out = fast.inputs[k:k + 1].copy(), fast.states[k:k + 1].copy(), fast.outputs[k:k + 1].copy()
        srm.current_isr(ins, st, params, out)
        cmp = gates[k, 4:10].view("<u2")
        assert list(out[0]["cmp"]) == list(cmp) and out[0]["gate_mode"] == gates[k, 10], k
    # the realistic worst case: measure the calls around the slowest one, assert the budget
    m = measure_isr(srm.current_isr, fast, state, params, outputs, repeats=3)
    worst = m.statistics()["worst_tick"]
    window = fast.between(max(0, worst - 50), worst + 50)
    assert worst in window.ticks and "ticks" in window.source
    checked = isr_timing.check(srm.current_isr, window, state, params, outputs, percentile=99.0)
    assert checked.statistics()["p99_ns"] < 20e3
    assert "trace" in checked.vectors.source


def test_trace_errors_are_one_line(tmp_path):
    scenario = load_scenario("srm-loria")
    with pytest.raises(ValueError, match="does not exist"):
        vectors_from_trace(tmp_path / "missing.log", scenario)
    with pytest.raises(ValueError, match="no PlantSample frame"):
        vectors_from_frames(scenario, [(0x100, bytes(8))])


def test_report_holds_every_figure_for_every_isr(srm_run):
    scenario, result, _ = srm_run
    report = build_report(result, {"run": {"mode": "lock-step (in-process)"}})
    t = report["isr_timing"]
    assert [s["name"] for s in t["isrs"]] == ["srm.current", "srm.speed"]
    keys = {"calls", "min_ns", "mean_ns", "p50_ns", "p99_ns", "p99_9_ns", "max_ns", "worst_tick",
            "histogram", "budget_ns", "overruns", "load", "target"}
    for s, calls in zip(t["isrs"], (1500, 150)):
        assert keys <= set(s) and s["calls"] == calls
        assert 0 < s["min_ns"] <= s["p50_ns"] <= s["p99_ns"] <= s["p99_9_ns"] <= s["max_ns"]
        assert 0 <= s["worst_tick"] < 1500 and 0 < s["load"] < 1
        assert sum(s["histogram"]["counts"]) == calls
    assert t["measurement_overhead"]["min_ns"] > 0
    assert "host_to_target" in t["assumption"] and t["overrun_policy"] is None
