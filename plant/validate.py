"""Shared checks for the plant's parameter dataclasses: one-line errors naming the key.

Used by the `from_dict` constructors and `__post_init__` of the dataclasses in
`plant.srm`, `plant.synrm`, `plant.converters`, `plant.mechanics` and `plant.sensors`.
"""
import math
from dataclasses import fields


def reject_unknown(section: str, given: dict, cls) -> None:
    """ValueError naming the first key of `given` that is not a field of `cls`."""
    known = [f.name for f in fields(cls)] + ["kind"]
    for key in given:
        if key not in known:
            raise ValueError(f"{section}.{key}: unknown key (known: {', '.join(sorted(set(known)))})")


def number(section: str, key: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    """`value` as a finite float within [lo, hi] (open ends where asked), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{section}.{key}: must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{section}.{key}: must be finite, got {value!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{section}.{key}: must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise ValueError(f"{section}.{key}: must be {'<' if hi_open else '<='} {hi}, got {value!r}")
    return v


def integer(section: str, key: str, value, *, lo=None, hi=None) -> int:
    """`value` as an int within [lo, hi], else ValueError (floats and bools refused)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{section}.{key}: must be an integer, got {value!r}")
    if lo is not None and value < lo:
        raise ValueError(f"{section}.{key}: must be >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ValueError(f"{section}.{key}: must be <= {hi}, got {value!r}")
    return value


def choice(section: str, key: str, value, options) -> str:
    if value not in options:
        raise ValueError(f"{section}.{key}: must be one of {', '.join(map(repr, options))}, got {value!r}")
    return value


def motor_from_dict(cls, section: dict, kind: str):
    """A motor parameter dataclass from a [motor] table: unknown keys refused, `kind`
    checked (it defaults to this motor's), the rest passed to the constructor."""
    reject_unknown("motor", section, cls)
    values = dict(section)
    given = values.pop("kind", kind)
    if given != kind:
        raise ValueError(f"motor.kind: {cls.__name__} needs {kind!r}, got {given!r}")
    return cls(**values)
