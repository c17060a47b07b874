"""Soak benchmark: a long lock-step run over the local bus, memory watched; then N at once.

    python tools/soak.py [--scenario srm-loria] [--duration 60] [--parallel 4] [--out DIR]

Part 1 runs `hil run SCENARIO --bus local` for `--duration` simulated seconds and samples
the resident memory (VmRSS) of the host process and of both node processes twice a
second while ticks run (not the host's collection after the last tick), placing each sample at the simulated time the plant had recorded by then (its
streamed rows, hil/nodes/sink.py). It reports, per process, the mean RSS over the first
and the last 10 simulated seconds and the growth between them (pass: < 10 %).
Part 2 starts `--parallel` identical runs at once and checks that each ends with exit
code 0 and signals.npz and trace.log bit-identical to part 1's (lock-step runs do not
depend on machine load). Prints one JSON document with the figures; exit code 1 on a
failed check. For people, not the test suite (it takes minutes).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

WINDOW = 10.0  # [s] simulated: the first and last windows compared


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def children(pid: int) -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    cmd = (d / "cmdline").read_bytes().split(b"\0")
                    out[int(d.name)] = "plant" if b"plant" in cmd else "firmware" if b"firmware" in cmd else "?"
            except (OSError, ValueError, IndexError):
                pass
    return out


def run_cmd(scenario: str, duration: float, out: Path) -> list[str]:
    return [sys.executable, "-m", "hil", "run", scenario, "--bus", "local", "--out", str(out),
            "--set", f"scenario.duration={duration}", "--no-plot", "--no-progress"]


def simulated_time(out: Path, tick: float) -> float:
    """[s] the simulated time the plant has streamed to disk so far."""
    meta, data = out / ".parts" / "plant.json", out / ".parts" / "plant.f64"
    try:
        width = len(json.loads(meta.read_text())["columns"])
        return data.stat().st_size // (8 * width) * tick
    except (OSError, ValueError):
        return 0.0


def soak(scenario: str, duration: float, out: Path, tick: float) -> dict:
    proc = subprocess.Popen(run_cmd(scenario, duration, out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    samples: dict[str, list] = {"host": [], "plant": [], "firmware": []}
    wall0 = time.monotonic()
    while proc.poll() is None:
        t_sim = simulated_time(out, tick)
        roles = {proc.pid: "host", **children(proc.pid)}
        for pid, role in roles.items():
            kib = rss_kib(pid)
            # only while the run goes: after the last tick the host assembles signals.npz
            # from the nodes' rows (a peak of its own, not growth)
            if kib is not None and role in samples and 0 < t_sim < duration - 2 * tick:
                samples[role].append((t_sim, kib))
        time.sleep(0.5)
    stdout, stderr = proc.communicate()
    wall = time.monotonic() - wall0
    figures = {"exit_code": proc.returncode, "wall_time_s": round(wall, 1),
               "simulated_s": duration, "realtime_factor": round(duration / wall, 3), "rss": {}}
    for role, rows in samples.items():
        if not rows:
            continue
        a = np.array(rows, dtype=float)
        first = a[a[:, 0] <= WINDOW, 1]
        last = a[a[:, 0] >= duration - WINDOW, 1]
        if len(first) and len(last):
            growth = (last.mean() - first.mean()) / first.mean()
            figures["rss"][role] = {"first_10s_mib": round(first.mean() / 1024, 1),
                                    "last_10s_mib": round(last.mean() / 1024, 1),
                                    "growth_percent": round(100 * growth, 2), "samples": len(a)}
    if proc.returncode != 0:
        figures["stderr"] = stderr.strip().splitlines()[-1:] if stderr else []
    return figures


def same_outputs(a: Path, b: Path) -> bool:
    if (a / "trace.log").read_bytes() != (b / "trace.log").read_bytes():
        return False
    x, y = np.load(a / "signals.npz"), np.load(b / "signals.npz")
    return sorted(x.files) == sorted(y.files) and all(np.array_equal(x[k], y[k]) for k in x.files)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="srm-loria")
    ap.add_argument("--duration", type=float, default=60.0, help="[s] simulated (default 60)")
    ap.add_argument("--parallel", type=int, default=4, help="runs at once in part 2 (default 4; 0: skip)")
    ap.add_argument("--parallel-duration", type=float, default=None,
                    help="[s] simulated per parallel run (default: --duration)")
    ap.add_argument("--out", default="out/soak")
    args = ap.parse_args(argv)
    if args.duration <= 2 * WINDOW:
        ap.error(f"--duration must be > {2 * WINDOW:g} s (two {WINDOW:g} s windows)")
    from hil.scenario import load_scenario

    tick = load_scenario(args.scenario).tick
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"scenario": args.scenario, "cpus": os.cpu_count()}
    report["soak"] = soak(args.scenario, args.duration, out / "soak", tick)
    ok = report["soak"]["exit_code"] == 0 and all(
        r["growth_percent"] < 10.0 for r in report["soak"]["rss"].values()) and len(report["soak"]["rss"]) == 3
    if args.parallel > 0:
        pdur = args.parallel_duration or args.duration
        reference = out / "soak"
        if pdur != args.duration:  # a single run of the parallel duration, for comparison
            reference = out / "reference"
            subprocess.run(run_cmd(args.scenario, pdur, reference), capture_output=True, check=False)
        wall0 = time.monotonic()
        procs = [subprocess.Popen(run_cmd(args.scenario, pdur, out / f"parallel-{i}"), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for i in range(args.parallel)]
        codes = [p.wait() for p in procs]
        for p in procs:
            p.communicate()
        identical = [c == 0 and same_outputs(reference, out / f"parallel-{i}") for i, c in enumerate(codes)]
        report["parallel"] = {"runs": args.parallel, "simulated_s": pdur, "exit_codes": codes,
                              "identical_to_single_run": identical,
                              "wall_time_s": round(time.monotonic() - wall0, 1)}
        ok = ok and all(identical)
    report["pass"] = ok
    print(json.dumps(report, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
