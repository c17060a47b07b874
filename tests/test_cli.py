"""The `hil` command refuses every bad argument with one line naming it and exit 2, before
any run starts; `hil --version`; the progress bar ends at 100 %; report.json states the
unit of every number it holds.
"""
import io
import json
import math
from pathlib import Path

import pytest

from hil.bus.transport import has_socketcan
from hil.cli import main
from hil.commands.run import progress_printer
from hil.report import unit_of

BUS_FORMS = [
    ("carrier-pigeon:0", "--bus: unknown transport 'carrier-pigeon'"),
    ("local:", "--bus: local: needs a name after the colon"),
    ("socketcan:", "--bus: socketcan: needs a name after the colon"),
    ("socketcan", "--bus: socketcan needs an interface"),
    ("socketcan:bad/name", "--bus: bad SocketCAN interface name"),
    ("", "--bus: empty transport"),
    ("auto:1", "--bus: 'auto' takes no channel"),
    ("udp_multicast:x", "--bus: udp_multicast is not allowed"),
    ("local:a b", "--bus: bad local channel name 'a b'"),
    ("virtual:", "--bus: virtual: needs a name after the colon"),
    ("socketcan:this-name-is-too-long", "--bus: bad SocketCAN interface name"),
]
if not has_socketcan():  # this kernel: SocketCAN refused up front, not a traceback
    BUS_FORMS.append(("socketcan:vcan0", "--bus socketcan:vcan0: no AF_CAN in this kernel"))


@pytest.fixture(scope="module")
def trace(tmp_path_factory):
    """A short run's trace.log (in-process) to hand to the trace and replay commands."""
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "srm-loria", "--set", "scenario.duration=0.005", "--in-process",
                 "--no-plot", "--no-progress", "--out", str(out)]) == 0
    return out


def cases(trace_dir: Path, tmp: Path):
    log = str(trace_dir / "trace.log")
    a_file = str(trace_dir / "report.json")
    short = ["--set", "scenario.duration=0.001"]
    out = []
    for spec, message in BUS_FORMS:
        out.append((["run", "--bus", spec, *short, "--out", str(tmp / "r")], message))
    for role in ("plant", "firmware"):
        out.append(([role, "srm-loria", "--bus", "carrier-pigeon:0"], "--bus: unknown transport"))
        out.append(([role, "srm-loria", "--bus", "local:"], "--bus: local: needs a name"))
        out.append(([role, "srm-loria", "--bus", "local:x", "--ticks", "-5"], "argument --ticks: must be >= 0"))
        out.append(([role, "srm-loria", "--bus", "local:x", "--timeout", "0"], "argument --timeout: must be"))
        out.append(([role, "srm-loria", "--bus", "local:x", "--parts", a_file], f"--parts {a_file}: is a file"))
        out.append(([role, "srm-loria"], "the following arguments are required: --bus"))
        if not has_socketcan():
            out.append(([role, "srm-loria", "--bus", "socketcan:vcan0"], "no AF_CAN in this kernel"))
    if not has_socketcan():
        out.append((["replay", log, "--onto", "socketcan:vcan0"], "--onto socketcan:vcan0: no AF_CAN"))
        out.append((["sweep", "srm-loria", "--grid", "scenario.seed=1,2", "--bus", "socketcan:vcan0",
                     "--serial", "--out", str(tmp / "sw")], "--bus socketcan:vcan0: no AF_CAN"))
    out += [
        (["run", "nosuch"], "unknown scenario 'nosuch'"),
        (["run", "--set", "nonsense"], "--set: expected section.key=value"),
        (["run", "--set", "scenario.duration=-1"], "scenario.duration: must be > 0"),
        (["run", "--fault", "bus.drop frame=Nope at=0.5"], "frame must be one of"),
        (["run", "--timeout", "-1"], "argument --timeout: must be a finite number of seconds > 0"),
        (["run", "--timeout", "nan"], "argument --timeout: must be a finite number of seconds > 0"),
        (["run", "--timeout", "x"], "argument --timeout: not a number of seconds"),
        (["run", "--in-process", *short, "--out", a_file], f"--out {a_file}: is a file"),
        (["run", "--in-process", "--bus", "local:x", *short], "--in-process runs without a bus"),
        (["run", "--in-process", "--realtime", *short], "it does not go with --bus or --realtime"),
        (["run", "--trace-format", "trc", *short], "--trace-format: trace format 'trc': PEAK TRC cannot carry"),
        (["run", "--trace-format", "log,xyz", *short], "--trace-format: trace format 'xyz': unknown format"),
        (["run", "--trace-format", "log,log", *short], "--trace-format: trace formats: log,log names one twice"),
        (["run", "--trace-epoch", "yesterday", *short], "--trace-epoch: not an ISO 8601 date"),
        (["run", "--trace-epoch", "1970-01-01", *short], "--trace-epoch: '1970-01-01' is before"),
        (["scenarios", "extra"], "unrecognized arguments: extra"),
        (["sweep", "srm-loria", "--grid", "scenario.seed=1,2", "--bus", "carrier-pigeon:0", "--serial",
          "--out", str(tmp / "sw")], "--bus: unknown transport 'carrier-pigeon'"),
        (["sweep", "srm-loria", "--grid", "nonsense", "--serial", "--out", str(tmp / "sw")],
         "--grid: expected section.key=VALUES"),
        (["sweep", "srm-loria", "--workers", "0", "--grid", "scenario.seed=1,2", "--out", str(tmp / "sw")],
         "--workers: must be an integer >= 1"),
        (["bench", "--quick", "--out", str(tmp / "no" / "x.json")], "--out: cannot write"),
        (["replay", log, "--onto", "local:"], "--onto: local: needs a name after the colon"),
        (["replay", log, "--onto", "carrier-pigeon:0"], "--onto: unknown transport"),
        (["replay", log, "--check", "firmware", "--node", "--bus", "bogus:1", "--scenario", "srm-loria"],
         "--bus: unknown transport 'bogus'"),
        (["replay", log, "--check", "firmware", "--node", "--timeout", "-1"], "argument --timeout: must be"),
        (["replay", log, "--check", "plant", "--node"], "--node goes with --check firmware"),
        (["replay", log, "--onto", "local:x", "--speed", "-1"], "--speed must be > 0"),
        (["replay", log, "--onto", "local:x", "--id", "zz"], "--id: not a CAN ID: 'zz'"),
        (["replay", log, "--onto", "local:x", "--ticks", "5:1"], "--ticks: expected A:B with A <= B"),
        (["replay", log, "--onto", "local:x", "--time", "x"], "--time: expected A:B"),
        (["replay", log, "--onto", "local:x", "--loop", "-1"], "--loop must be >= 0"),
        (["replay", str(tmp / "nothere.log"), "--check", "plant"], "does not exist"),
        (["replay", log, "--check", "firmware", "--tolerance", "x"], "--tolerance: expected FRAME.SIGNAL=VALUE"),
        (["trace", "info", log, "--max", "-1"], "argument --max: must be >= 0"),
        (["trace", "info", log, "--max", "x"], "argument --max: not a whole number"),
        (["trace", "decode", log, "--out", str(tmp / "no" / "d.csv")], "--out: cannot write"),
        (["trace", "decode", log, "--out", str(tmp / "d.txt")], "must end in .csv or .npz"),
        (["trace", "decode", log, "--out", str(tmp / "d.csv"), "--frame", "Nope"], "unknown frame 'Nope'"),
        (["trace", "plot", log, "--out", str(tmp / "p.png")], "--signal: name at least one"),
        (["trace", "plot", log, "--signal", "Nope", "--out", str(tmp / "p.png")], "'Nope' is not FRAME.SIGNAL"),
        (["trace", "plot", log, "--signal", "DriveStatus.speed", "--out", str(tmp / "no" / "p.png")],
         "--out: cannot write"),
        (["trace", "diff", log, str(tmp / "nothere.log")], "does not exist"),
        (["trace", "diff", log, log, "--tolerance", "speed=-1"], "the tolerance must be a finite number >= 0"),
        (["trace", "diff", log, log, "--tolerances", str(tmp / "none.toml")], "tolerance file not found"),
        (["trace", "convert", log, str(tmp / "x.trc")], "PEAK TRC cannot carry CAN FD frames"),
        (["trace", "convert", log, str(tmp / "x.csv")], "python-can CSV cannot carry CAN FD frames"),
        (["trace", "convert", log, str(tmp / "x.xyz")], "unknown format '.xyz'"),
        (["trace", "convert", log, log], "the destination is the source"),
        (["trace", "convert", log, str(tmp / "c.log"), "--channel", "a b"], "--channel: trace channel must be"),
        (["trace", "nosuch"], "invalid choice: 'nosuch'"),
        (["trace", "info"], "the following arguments are required: trace"),
        (["schema"], "the following arguments are required: which"),
        (["schema", "nosuch"], "invalid choice: 'nosuch'"),
        (["schema", "report", "--markdown"], "--markdown goes with `hil schema scenario`"),
        (["schema", "scenario", "--out", str(tmp / "no" / "s.json")], "--out: cannot write"),
        (["replay", log, "--onto", "local:x", "--speed", "fast"], "argument --speed: invalid float value"),
        (["nosuch"], "invalid choice: 'nosuch'"),
        (["--bogus"], "unrecognized option --bogus"),
    ]
    return out


def _main(argv):
    """main's exit code, argparse's own errors (SystemExit) included."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_every_bad_argument_is_one_line_naming_it_and_exit_2(trace, tmp_path, capsys):
    for argv, message in cases(trace, tmp_path):
        code = _main(argv)
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and message in lines[0], (argv, code, captured.err)
        assert "Traceback" not in captured.err
    assert not (tmp_path / "r").exists()  # a refused run starts nothing, writes nothing


def test_version(capsys):
    from importlib.metadata import version

    assert _main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hil {version('hil')}"


def test_the_progress_bar_ends_at_100_percent(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    show = progress_printer(True, 1e-4)
    for done in range(0, 17521, 1000):  # throttled: most of these are not drawn
        show(done, 20000, 1.0)
    show(17520, 20000, 1.0, final=False)
    show(20000, 20000, 2.0, final=True)
    last = err.getvalue().split("\r")[-1]
    assert "[" + "#" * 30 + "]" in last and "100.0 %" in last and "2.000 / 2.000 s" in last
    err.truncate(0)
    show(17520, 20000, 2.0, final=True)  # a run that stopped early says where
    assert "87.6 %" in err.getvalue() and "1.752 / 2.000 s" in err.getvalue()


def numbers(doc, path=""):
    """(dotted path, value) of every number in a JSON document, list items as []."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from numbers(v, f"{path}.{k}" if path else k)
    elif isinstance(doc, list):
        for v in doc:
            yield from numbers(v, f"{path}[]")
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        yield path, doc


@pytest.mark.parametrize("mode", ["in-process", "local"])
def test_report_json_states_the_unit_of_every_number(tmp_path, mode):
    out = tmp_path / "r"
    bus = ["--in-process"] if mode == "in-process" else ["--bus", "local"]
    assert main(["run", "srm-loria", "--set", "scenario.duration=0.01", *bus, "--no-plot",
                 "--no-progress", "--fault", "bus.drop frame=PlantSample tick=30 count=1",
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["units"] == [list(p) for p in __import__("hil.report").report.UNITS]
    without = sorted({p for p, _ in numbers({k: v for k, v in report.items() if k != "units"})
                      if unit_of(p) is None})
    assert not without, without
    load = report["bus"]["load"]
    assert unit_of("bus.load.load_percent").startswith("%")
    # percent: the 10 kHz frames overload a 500 kbit/s bus several times over
    assert load["load_percent"] > 100 and load["over_100_percent"]
    assert math.isclose(load["load_percent"], sum(load["per_frame_percent"].values()))
    assert unit_of("isr_timing.isrs[].load").startswith("share")
    assert unit_of("run.wall_time") == "s" and unit_of("run.nodes.plant.slip_s") == "s"
