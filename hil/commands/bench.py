"""`hil bench`: the emulator's speed figures against its targets (hil.bench)."""
from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="measure the emulator's speed: batch, bus, real time, start-up, memory")
    p.add_argument("--json", action="store_true", help="print the figures as JSON instead of a table")
    p.add_argument("--quick", action="store_true",
                   help="short runs, one repeat each (a smoke test: the figures are noisy)")
    p.add_argument("--no-cold", action="store_true",
                   help="skip the cold-cache start-up (it recompiles everything: about a minute)")
    p.add_argument("--out", default=None, help="also write the JSON to this file")
    p.add_argument("--only", choices=("sweep", "whole_run"), default=None,
                   help="one row and its targets: 'sweep' (hil sweep on the local Dask cluster "
                        "against one worker), 'whole_run' (a 10 s hil run, start to end)")
    p.set_defaults(func=handle)


def handle(args) -> int:
    from hil.bench import closing_note, format_table, run_bench, run_only
    from hil.commands import writable_file
    from hil.errors import NodeError, ScenarioError

    if args.out:
        writable_file(args.out)  # before minutes of measuring

    def say(line):
        print(f"hil bench: {line}", file=sys.stderr, flush=True)

    try:
        results = (run_bench(quick=args.quick, cold=not args.no_cold, say=say) if args.only is None
                   else run_only(args.only, quick=args.quick, say=say))
    except RuntimeError as exc:  # a run inside the bench failed: name it, no traceback
        raise NodeError(f"a benchmark run failed: {exc}") from None
    results["closing_note"] = closing_note(results)
    text = json.dumps(results, indent=2)
    if args.out:
        try:
            with open(args.out, "w") as f:
                f.write(text + "\n")
        except OSError as exc:
            raise ScenarioError(f"--out: cannot write {args.out}: {exc.strerror or exc}") from None
    if args.json:
        print(text)
    else:
        print(format_table(results))
        print()
        print(results["closing_note"])
    return 0
