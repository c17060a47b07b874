"""The `hil` subcommands: one module each, registered in hil.cli.COMMAND_MODULES.

Each module has `add_parser(subparsers)`, which adds its subcommand and sets
`func=handler` on it; `handler(args) -> int` returns the exit code and raises
hil.errors.HilError (ScenarioError: exit 2) for the one-line error the CLI prints.
The argument checks they share are here: `checked_bus`, the argparse types
`positive_seconds` and `count`, `output_dir` and `writable_file`, each refusing a bad
value in one line naming the option before any work starts.
"""
from __future__ import annotations

import argparse
import math

DEFAULT_SCENARIO = "srm-loria"


def scenario_args(p, required=True):
    if required:
        p.add_argument("scenario", help="a shipped scenario name (see `hil scenarios`) or a TOML file")
    else:
        p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                       help=f"a shipped scenario name or a TOML file (default {DEFAULT_SCENARIO})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value (TOML syntax), repeatable")


def checked_bus(spec: str, option: str = "--bus"):
    """The `--bus` value parsed and checked before anything starts (hil.bus.transport
    .check_bus_spec); a bad one is a ScenarioError naming `option`."""
    from hil.bus.transport import check_bus_spec
    from hil.errors import ScenarioError

    try:
        return check_bus_spec(spec)
    except ValueError as exc:
        message = str(exc)
        if option != "--bus" and message.startswith("--bus"):
            message = option + message[len("--bus"):]
        raise ScenarioError(message) from None


def positive_seconds(text: str) -> float:
    """argparse type of a duration option: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


def count(text: str) -> int:
    """argparse type of a count option: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def output_dir(path, option: str = "--out"):
    """`path` made a directory (parents too) and shown writable (hil.out_dir.check); an
    OutDirError naming `option` when it cannot be (a file of that name, a read-only file
    system, no permission, a full disk)."""
    from hil.out_dir import check

    return check(path, option)


def writable_file(path, option: str = "--out"):
    """A ScenarioError naming `option` unless `path` can be written (checked before any
    long work: its directory exists, and it is not a directory)."""
    from pathlib import Path

    from hil.errors import ScenarioError

    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"{option}: {path} is a directory")
    if not path.parent.is_dir():
        raise ScenarioError(f"{option}: cannot write {path}: no directory {path.parent}")
    return path
