"""A run's output directory: checked before anything starts, held by one run at a time.

`check(path, option)` makes the directory (parents too) and proves it can be written (a
byte into an unnamed file of it), or raises OutDirError naming the option, the
directory and why (a file of that name, a read-only file system, no permission, a full
disk). `hold(path, option)` is the advisory lock a run keeps on the directory for its
whole length (`flock` on a descriptor of the directory itself: nothing is left in it,
and the lock dies with the process, so a killed run never blocks the next); a second run
into the same directory meanwhile is refused with OutDirError naming the holder's pid.
`written(path)` turns the OSError of a write into a WriteError naming the file,
`write_whole(path, text)` writes a file whole or not at all (a full disk leaves no torn
report), and `write_failure(err)` is the `run.failure` of report.json for a run it ended.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

from hil.errors import OutDirError, WriteError


def check(path, option: str = "--out") -> Path:
    """`path` made a directory and shown writable; OutDirError naming `option` if not."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutDirError(f"{option} {path}: is a file")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutDirError(f"{option} {path}: cannot make the directory: {exc.strerror or exc}") from None
    try:
        with tempfile.TemporaryFile(dir=path) as probe:  # unnamed where the system can (O_TMPFILE)
            probe.write(b"\0")
            probe.flush()
    except OSError as exc:
        raise OutDirError(f"{option} {path}: cannot write there: {exc.strerror or exc}") from None
    return path


def holder(path) -> int | None:
    """The pid holding a flock on the directory `path` (from /proc/locks), or None."""
    try:
        st = os.stat(path)
        with open("/proc/locks") as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    where = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for line in lines:
        fields = line.split()
        if "->" in fields:  # a waiter, not the holder
            continue
        if len(fields) >= 6 and fields[1] == "FLOCK" and fields[5] == where:
            try:
                return int(fields[4])
            except ValueError:
                return None
    return None


@contextlib.contextmanager
def hold(path, option: str = "--out"):
    """The run's lock on its output directory, held while the block runs; OutDirError
    when another run holds it. `path` None (a run that writes nothing): no lock."""
    if path is None:
        yield None
        return
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)  # not inherited by the nodes (PEP 446)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = holder(path)
            by = f"another hil run (pid {pid})" if pid else "another hil run"
            raise OutDirError(f"{option} {path}: {by} is writing there; one run at a time "
                              f"into a directory") from None
        yield path
    finally:
        os.close(fd)


@contextlib.contextmanager
def written(path):
    """The block's OSError as a WriteError naming `path`."""
    try:
        yield
    except WriteError:
        raise
    except OSError as exc:
        raise WriteError.of(exc, path) from None


def write_whole(path, text: str) -> None:
    """`text` into `path` through a file beside it renamed into place: the old file or
    the new one, never half of one; WriteError naming `path` if it cannot be written."""
    path = Path(path)
    aside = path.with_name(f".{path.name}.writing")
    try:
        with written(path):
            aside.write_text(text)
            os.replace(aside, path)
    finally:
        aside.unlink(missing_ok=True)


def write_failure(exc: WriteError) -> dict:
    """report.json's `run.failure` of a run a file that could not be written ended."""
    return {"node": None, "how": str(exc), "signal": None, "exit_code": None,
            "error": exc.reason, "file": exc.path}
