"""The DBC side of the wire format (hil/wire): load `hil.dbc` once, decode frames for tools.

`hil/wire/hil.dbc` is the one definition of the frames; `frames.py` is its fast
twin for the hot path. This module is for people and tools (trace viewers, reports,
tests): it goes through cantools, which is slow but reads the DBC itself.
"""
from functools import lru_cache
from importlib import resources
from pathlib import Path

import cantools


def dbc_path() -> Path:
    """Path of the shipped `hil.dbc`."""
    return Path(str(resources.files("hil.wire").joinpath("hil.dbc")))


@lru_cache(maxsize=1)
def database() -> "cantools.database.can.Database":
    """The cantools database of `hil.dbc`, loaded once with strict checks."""
    return cantools.database.load_file(str(dbc_path()), strict=True)


def decode(frame, data=None, *, choices: bool = True, scaling: bool = True) -> dict:
    """Decode one frame with the DBC: a python-can Message, an (id, data) pair, or id, data.

    Returns the signal values by name plus `"_frame"` (the frame's name). With
    `choices` the value tables give names ("PWM", "run"...); with `scaling` values are
    physical (speed in rad/s), else raw integers.
    """
    if data is None:
        if hasattr(frame, "arbitration_id"):
            frame_id, data = frame.arbitration_id, frame.data
        else:
            try:
                frame_id, data = frame
            except (TypeError, ValueError):
                raise ValueError(
                    f"decode: expected a can.Message, an (id, data) pair or id and data, "
                    f"got {frame!r}") from None
    else:
        frame_id = frame
    try:
        message = database().get_message_by_frame_id(int(frame_id))
    except KeyError:
        raise ValueError(f"decode: frame id 0x{int(frame_id):03X} is not in {dbc_path().name}") \
            from None
    payload = bytes(data)
    if len(payload) != message.length:
        raise ValueError(f"decode: {message.name} (0x{message.frame_id:03X}) has "
                         f"{message.length} bytes, got {len(payload)}")
    values = message.decode(payload, decode_choices=choices, scaling=scaling)
    values = {name: (str(v) if choices and not isinstance(v, (int, float)) else v)
              for name, v in values.items()}
    values["_frame"] = message.name
    return values
