"""The processes a `hil run` (or any host of node processes) leaves: its node launcher and
nodes carry HIL_PARENT_PID=<the host's pid> (hil.stop_signals), so they are found by it,
whoever their parent is by then. Shared by the tests that check that nothing of a run
outlives it."""
import time
from pathlib import Path


def left_by(pid: int, grace: float = 3.0) -> list[int]:
    """The live processes started for the host `pid`, after waiting up to `grace` s for
    them to go."""
    mark = f"HIL_PARENT_PID={pid}".encode()
    deadline = time.monotonic() + grace
    while True:
        left = []
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and mark in (d / "environ").read_bytes().split(b"\0") \
                        and (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    left.append(int(d.name))
            except OSError:
                continue
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)
