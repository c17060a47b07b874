"""Real-time runs with a deliberately slow ISR : overruns, missed
GateCommands and the overrun policy, through `hil run --realtime --bus local`.

The firmware is tests/slow_firmware.py (srm-pi2d whose current ISR busy-waits 2.5 ms on
ticks 25, 75, 125, ...), named in the scenario as "slow_firmware:FIRMWARE"; the node
processes find it because the test puts tests/ on their PYTHONPATH. The tick is 1 ms, not
the scenario's 100 us: a Python plant node on two shared cores cannot hold a 10 kHz
real-time schedule (it falls behind and then misses every deadline, slow ISR or not), but
holds 1 kHz, so the misses counted here are the slow ISR's.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import slow_firmware

TESTS = Path(__file__).resolve().parent
TICKS = 500  # 0.5 s at 1 ms: 10 slow calls


def hil_run(out: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), env.get("PYTHONPATH", "")) if p)
    cmd = [sys.executable, "-m", "hil", "run", "srm-loria", "--realtime", "--bus", "local",
           "--out", str(out), "--no-plot", "--no-progress",
           "--set", 'firmware.name="slow_firmware:FIRMWARE"', "--set", "scenario.tick=1e-3",
           "--set", f"scenario.duration={TICKS * 1e-3}"]
    for o in overrides:
        cmd += ["--set", o]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)


def test_slow_isr_overruns_and_missed_gate_commands_are_reported(tmp_path):
    proc = hil_run(tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    timing = report["isr_timing"]
    slow = {s["name"]: s for s in timing["isrs"]}["test.slow_current"]
    n_slow = slow_firmware.slow_ticks(TICKS)
    assert n_slow == 10
    # every call measured, every slow call over its 20 us budget, the worst one a slow tick
    assert slow["calls"] == TICKS
    assert slow["overruns"] >= n_slow
    assert slow["max_ns"] >= slow_firmware.SLOW_NS
    assert (slow["worst_tick"] - slow_firmware.SLOW_FIRST) % slow_firmware.SLOW_EVERY == 0
    assert slow["p50_ns"] < 20e3 and slow["p99_9_ns"] >= slow_firmware.SLOW_NS * 0.98
    # a 2.5 ms call makes its GateCommand miss the 1 ms deadline: the plant counts misses
    # (how many varies with the machine's load: not asserted per slow call)
    plant = report["run"]["nodes"]["plant"]
    assert plant["missed_deadlines"] >= 1
    assert timing["missed_gate_commands"] == plant["missed_deadlines"]
    # each real-time node says how it was scheduled (SCHED_FIFO where the system allows it)
    for role in ("plant", "firmware"):
        assert report["run"]["nodes"][role]["scheduling"].startswith(("SCHED_FIFO", "SCHED_OTHER"))
    # the default policy counts them all, from the first slow tick on: every call over
    # budget as it happens (a call the host interrupted too; the report's re-run tells
    # those apart afterwards: over_budget = overruns + interrupted)
    policy = timing["overrun_policy"]
    assert policy["policy"] == "count" and policy["stopped_at_tick"] is None
    assert policy["overruns_counted"]["test.slow_current"] == slow["over_budget"]
    assert slow["over_budget"] == slow["overruns"] + slow["interrupted"]
    assert policy["first_counted_tick"] <= slow_firmware.SLOW_FIRST
    # the summary line of hil run names the ISR with its overruns
    assert f"overruns {slow['overruns']}" in proc.stdout and "test.slow_current" in proc.stdout


def test_stop_policy_ends_the_run_after_the_grace_period(tmp_path):
    grace = 30  # the slow call of tick 25 is excused; the one of tick 75 stops the run
    proc = hil_run(tmp_path, 'timing.overrun_policy="stop"', f"timing.grace_ticks={grace}")
    assert proc.returncode == 1
    message = proc.stderr.strip().splitlines()[-1]
    assert "test.slow_current overran its budget of 20 us at tick" in message
    assert "timing.overrun_policy = 'stop'" in message and "grace of 30 ticks" in message
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["run"]["outcome"] == "failed"
    policy = report["isr_timing"]["overrun_policy"]
    assert policy["policy"] == "stop" and policy["grace_ticks"] == grace
    assert policy["overruns_in_grace"]["test.slow_current"] >= 1  # tick 25
    assert grace <= policy["stopped_at_tick"] <= slow_firmware.SLOW_FIRST + slow_firmware.SLOW_EVERY
    assert f"at tick {policy['stopped_at_tick']}" in message
    assert report["run"]["ticks"] < TICKS
