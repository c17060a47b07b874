"""`hil scenarios`: the shipped scenarios, one line each."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=handle)


def handle(args) -> int:
    from hil.scenario import list_scenarios

    rows = list_scenarios()
    width = max(len(n) for n, _ in rows)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return 0
