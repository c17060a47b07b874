"""What is in a trace and what is wrong with it (hil/tracetools): `hil trace info`.

`inspect_trace(trace)` counts frames per ID (names from the DBC), finds the tick range
and duration, and lists the damage by position (the frame's 1-based number in the file):
frames of the wrong length, bad CRC-8 bytes, missing ticks (gaps), ticks out of order and
repeated ticks of the 10 kHz frames, skipped or repeated alive counters of the 1 kHz
frames, timestamps going backwards, plus what `load_trace` found (a cut file). Frames
whose ID is not in the DBC are counted and skipped.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hil.tracetools.load import Problem, Trace
from hil.wire import frames

ALIVE_IDS = (frames.DRIVE_COMMAND_ID, frames.DRIVE_STATUS_ID)  # frames with an alive counter
NOTES = ("duplicate",)  # problem kinds that are not damage


def frame_name(can_id: int) -> str:
    spec = frames.FRAMES.get(int(can_id))
    return spec[0] if spec else f"0x{int(can_id):03X}"


@njit(cache=True)
def _crc_ok_all(data, lengths, out):
    """out[i] = CRC-8/AUTOSAR of data[i, :len-1] equals data[i, len-1]."""
    for i in range(data.shape[0]):
        n = lengths[i]
        out[i] = n >= 1 and frames.crc8_autosar(data[i], n - 1) == data[i, n - 1]


def crc_ok(trace: Trace) -> np.ndarray:
    """bool per frame: its last byte is the CRC of the others (meaningful for DBC frames)."""
    out = np.zeros(len(trace), dtype=np.bool_)
    if len(trace):
        _crc_ok_all(trace.data, trace.length, out)
    return out


def known_frames(trace: Trace) -> np.ndarray:
    """bool per frame: its ID is one of the DBC's frames."""
    return np.isin(trace.can_id, list(frames.FRAMES))


def well_formed(trace: Trace) -> np.ndarray:
    """bool per frame: a DBC frame of the right length with a good CRC."""
    expected = np.array([frames.FRAMES.get(int(i), ("", -1))[1] for i in trace.can_id],
                        dtype=np.int64)
    return known_frames(trace) & (trace.length == expected) & crc_ok(trace)


@dataclass
class TraceInfo:
    frames: int
    by_id: dict            # name -> count (DBC frames)
    unknown_ids: dict      # "0x123" -> count (not in the DBC: skipped)
    first_tick: int | None
    last_tick: int | None
    ticks: int             # distinct PlantSample ticks
    duration: float        # [s] last - first timestamp
    problems: list = field(default_factory=list)

    @property
    def damage(self) -> list:
        """The problems that are damage; a repeated frame is legal on CAN (a resend), noted only."""
        return [p for p in self.problems if p.kind not in NOTES]

    @property
    def clean(self) -> bool:
        return not self.damage

    def count(self, kind: str) -> int:
        return sum(1 for p in self.problems if p.kind == kind)


def _sequence_problems(name, positions, values, modulus, problems):
    """Gaps, reordering and repeats in a counter that should step by 1 (mod `modulus`)."""
    prev = None
    highest = None
    for pos, v in zip(positions, values):
        v = int(v)
        where = f"frame {pos + 1}"
        if prev is None:
            prev = highest = v
            continue
        if modulus:  # a wrapping counter: judge by the step
            step = (v - prev) % modulus
            if step == 1:
                pass
            elif step == 0:
                problems.append(Problem("duplicate", pos + 1, f"{where}: {name} alive {v} repeated"))
            elif step > modulus // 2:
                problems.append(Problem("order", pos + 1, f"{where}: {name} alive {v} out of order "
                                                          f"(after {prev})"))
            else:
                problems.append(Problem("gap", pos + 1, f"{where}: {step - 1} {name} frame(s) missing "
                                                        f"(alive {prev} then {v})"))
            prev = v
            continue
        if v == highest + 1:
            pass
        elif v <= highest:
            kind = "duplicate" if v == prev else "order"
            what = "repeated" if v == prev else f"out of order (after tick {highest})"
            problems.append(Problem(kind, pos + 1, f"{where}: {name} tick {v} {what}", tick=v))
        else:
            missing = v - highest - 1
            span = f"tick {highest + 1}" if missing == 1 else f"ticks {highest + 1}-{v - 1}"
            problems.append(Problem("gap", pos + 1, f"{where}: {name} {span} missing "
                                                    f"({missing} tick(s))", tick=highest + 1))
        prev = v
        highest = max(highest, v)


def inspect_trace(trace: Trace) -> TraceInfo:
    """Counts, tick range, duration and every problem of `trace`, by position."""
    problems = list(trace.problems)
    known = known_frames(trace)
    good_crc = crc_ok(trace)
    by_id = {}
    for can_id, spec in frames.FRAMES.items():
        n = int(np.count_nonzero(trace.can_id == can_id))
        if n:
            by_id[spec[0]] = n
    unknown = {}
    for can_id in trace.can_id[~known]:
        key = f"0x{int(can_id):03X}"
        unknown[key] = unknown.get(key, 0) + 1
    ticks = trace.tick_in_payload
    usable = np.zeros(len(trace), dtype=bool)
    for i in np.nonzero(known)[0]:
        name, expected = frames.FRAMES[int(trace.can_id[i])][:2]
        tick = int(ticks[i]) if ticks[i] >= 0 else None
        at = f" (tick {tick})" if tick is not None else ""
        if trace.length[i] != expected:
            problems.append(Problem("length", i + 1, f"frame {i + 1}: {name}{at} has "
                                                     f"{trace.length[i]} bytes, expected {expected}", tick))
        elif not good_crc[i]:
            problems.append(Problem("crc", i + 1, f"frame {i + 1}: {name}{at} bad CRC "
                                                  f"(0x{trace.data[i, expected - 1]:02X})", tick))
        else:
            usable[i] = True
    for can_id in (frames.PLANT_SAMPLE_ID, frames.GATE_COMMAND_ID):
        sel = np.nonzero(usable & (trace.can_id == can_id))[0]
        _sequence_problems(frame_name(can_id), sel, ticks[sel], 0, problems)
    for can_id in ALIVE_IDS:
        sel = np.nonzero(usable & (trace.can_id == can_id))[0]
        _sequence_problems(frame_name(can_id), sel, trace.data[sel, 6], 256, problems)
    back = np.nonzero(np.diff(trace.t) < 0)[0]
    for i in back:
        problems.append(Problem("time", int(i) + 2, f"frame {i + 2}: timestamp {trace.t[i + 1]:.6f} s "
                                                    f"before the previous {trace.t[i]:.6f} s"))
    problems.sort(key=lambda p: (p.frame if p.frame is not None else -1))
    sample_ticks = ticks[usable & (trace.can_id == frames.PLANT_SAMPLE_ID)]
    return TraceInfo(
        frames=len(trace), by_id=by_id, unknown_ids=unknown,
        first_tick=int(sample_ticks.min()) if len(sample_ticks) else None,
        last_tick=int(sample_ticks.max()) if len(sample_ticks) else None,
        ticks=int(len(np.unique(sample_ticks))),
        duration=float(trace.t[-1] - trace.t[0]) if len(trace) else 0.0,
        problems=problems)


def format_info(info: TraceInfo, path, max_listed: int = 10) -> list[str]:
    """The lines `hil trace info` prints."""
    lines = [f"{path}: {info.frames} frames, {info.duration:.6f} s"]
    if info.first_tick is not None:
        lines.append(f"  ticks: {info.ticks} (PlantSample {info.first_tick} .. {info.last_tick})")
    for name, n in info.by_id.items():
        can_id = next(i for i, s in frames.FRAMES.items() if s[0] == name)
        lines.append(f"  0x{can_id:03X} {name:<13} {n:>8} frames")
    for key, n in info.unknown_ids.items():
        lines.append(f"  {key} not in the DBC  {n:>8} frames (skipped)")
    kinds = ("truncated", "unreadable", "length", "crc", "gap", "order", "duplicate", "time")
    summary = ", ".join(f"{info.count(k)} {label}" for k, label in zip(kinds, (
        "truncated", "unreadable", "wrong length", "CRC errors", "gaps", "out of order",
        "repeated", "time reversals")) if info.count(k))
    lines.append(f"  problems: {summary or 'none'}")
    for p in info.problems[:max_listed]:
        lines.append(f"    {p.message}")
    if len(info.problems) > max_listed:
        lines.append(f"    ... and {len(info.problems) - max_listed} more")
    return lines
