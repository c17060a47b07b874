"""A faulted lock-step run over the local bus (separate plant and firmware processes) is
bit-identical to the in-process runner: bus faults are applied by the senders, from the
same seeded tick-indexed plan, and the receivers know what not to wait for.
"""
import json
import subprocess
import sys

import numpy as np

FAULTS = ["bus.drop frame=PlantSample tick=300", "bus.corrupt frame=GateCommand tick=350 count=2",
          "bus.corrupt frame=PlantSample tick=420 field=payload count=1",
          "bus.duplicate frame=PlantSample tick=500 count=1", "bus.delay frame=GateCommand ticks=3 tick=550 count=1",
          "bus.reorder frame=PlantSample tick=601 count=1", "bus.drop frame=DriveCommand tick=40",
          "bus.drop frame=DriveStatus tick=70", "bus.burst frame=GateCommand tick=650 duration=0.002",
          "sensor.adc_noise channel=ia rms=3 tick=100 duration=0.02", "bus.drop frame=GateCommand tick=720"]


def hil_run(out, *extra):
    cmd = [sys.executable, "-m", "hil", "run", "srm-loria", "--set", "scenario.duration=0.08",
           "--set", "reference.t_rise=0.03", "--no-plot", "--no-progress", "--out", str(out), *extra]
    for f in FAULTS:
        cmd += ["--fault", f]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads((out / "report.json").read_text())


def test_faulted_bus_run_equals_the_in_process_run(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_CAN_DIR", str(tmp_path / "can"))
    bus = hil_run(tmp_path / "bus", "--bus", "local")
    mem = hil_run(tmp_path / "mem", "--in-process")
    assert (tmp_path / "bus" / "trace.log").read_bytes() == (tmp_path / "mem" / "trace.log").read_bytes()
    a, b = np.load(tmp_path / "bus" / "signals.npz"), np.load(tmp_path / "mem" / "signals.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
    for key in ("prot_missed_samples", "prot_bad_samples", "prot_alive_errors", "stale_samples",
                "stale_gates", "prot_fault"):
        assert bus["counters"][key] == mem["counters"][key], key
    assert bus["counters"]["prot_missed_samples"] == 2  # the drop at 300, the reorder at 601
    assert bus["faults"] == mem["faults"] and len(bus["faults"]) == len(FAULTS)
    assert all(f["started_tick"] is not None for f in bus["faults"])
