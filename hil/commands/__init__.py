"""The `hil` subcommands: one module each, registered in hil.cli.COMMAND_MODULES.

Each module has `add_parser(subparsers)`, which adds its subcommand and sets
`func=handler` on it; `handler(args) -> int` returns the exit code and raises
hil.errors.HilError (ScenarioError: exit 2) for the one-line error the CLI prints.
"""
from __future__ import annotations

DEFAULT_SCENARIO = "srm-loria"


def scenario_args(p, required=True):
    if required:
        p.add_argument("scenario", help="a shipped scenario name (see `hil scenarios`) or a TOML file")
    else:
        p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                       help=f"a shipped scenario name or a TOML file (default {DEFAULT_SCENARIO})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value (TOML syntax), repeatable")


