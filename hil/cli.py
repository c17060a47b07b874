"""The `hil` command. Each subcommand lives in its own module of hil.commands.

    hil run [SCENARIO] [--bus auto|socketcan:IFACE|local:NAME|virtual] [--out DIR] ...
    hil plant SCENARIO --bus SPEC ...      hil firmware SCENARIO --bus SPEC ...
    hil scenarios                          hil sweep SCENARIO --grid SECTION.KEY=V1,V2 ...
    hil schema scenario|report

Usage errors (bad arguments, a wrong scenario or --set value, a bad trace) print one line
and exit 2; a run that fails (a node died) prints one line, keeps its outputs and exits 1;
Ctrl-C, SIGTERM and SIGHUP stop any command the same way (one line, outputs kept) with
exit code 128 + the signal's number: 130, 143, 129. Never a traceback for the user's
mistakes.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from hil.errors import HilError, ScenarioError

COMMAND_MODULES = (
    "hil.commands.run",
    "hil.commands.nodes",
    "hil.commands.scenarios",
    "hil.commands.bench",
    "hil.commands.replay",
    "hil.commands.trace",
    "hil.commands.sweep",
    "hil.commands.schema",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit 2, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def _version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" for a source tree."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hil")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hil", description="Fixed-step emulator of embedded motor-drive firmware.")
    parser.add_argument("--version", action="version", version=f"hil {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def environment_error() -> str | None:
    """One line naming a bad HIL_* environment value (HIL_CLOCK, read by the firmware
    runtime at import; HIL_RT_PRIORITY, by a real-time node) or a NUMBA_DISABLE_JIT that
    turns the compiler off, or None."""
    from firmware.clock_choice import setting_error
    from hil.environment import jit_setting_error, rt_priority_setting

    # light: the firmware clock itself (numba's start-up, a second) is imported later,
    # by whatever needs it: a bus run starts its nodes first
    return jit_setting_error() or setting_error() or rt_priority_setting()[1]


def command_line() -> None:
    """The `hil` process (the console script, `python -m hil`, a run's nodes): main(),
    then the exit. The objects of the process are frozen out of the interpreter's last
    garbage collections first: walking the hundred thousand objects numba and LLVM made
    took 0.4-0.7 s of every exit here, the end of `hil run` and of each node it waits for
    (files are closed by then; the OS takes back the memory)."""
    import gc

    code = main()
    gc.freeze()
    sys.exit(code)


def main(argv=None) -> int:
    error = environment_error()
    if error:
        print(f"hil: {error}", file=sys.stderr)
        return 2
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version"):
        # argparse would only say that a command is missing
        print(f"hil: error: unrecognized option {argv[0]} (hil -h lists the commands)", file=sys.stderr)
        return 2
    from hil.stop_signals import as_stopped, stop_on_signals

    args = build_parser().parse_args(argv)
    try:
        with stop_on_signals():  # SIGTERM and SIGHUP stop a command as Ctrl-C does
            return args.func(args)
    except ScenarioError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return 2
    except HilError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP: 128 + the signal's number
        stopped = as_stopped(exc)
        print(f"hil {args.command}: {stopped.reason}", file=sys.stderr)
        return stopped.exit_code
    except BrokenPipeError:
        return 1
