"""Stop signals and parent death: how `hil run` and its node processes end on request.

SIGINT (Ctrl-C), SIGTERM and SIGHUP all mean "stop and keep everything": inside
`stop_on_signals()` each raises `Stopped` (a KeyboardInterrupt, so whatever already
handles Ctrl-C handles the others the same way) at the next Python bytecode, which unwinds
through the `finally` blocks that write a process's recordings. The exit code after it
is the conventional 128 + signal number: 130 (SIGINT), 143 (SIGTERM), 129 (SIGHUP).

A node process started by `hil run` (HIL_PARENT_PID set to the host's pid) asks the
kernel for SIGTERM when its parent dies (`exit_with_parent`, prctl PR_SET_PDEATHSIG): a
host killed with SIGKILL cannot tell its nodes to stop, the kernel does it for it, and
they stop through the same path, leave their recordings and the bus.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PARENT_ENV = "HIL_PARENT_PID"  # set by `hil run` for its node processes
PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Stopped(KeyboardInterrupt):
    """A stop signal arrived: `signum`, its `name` and the process's `exit_code`."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        return signal_name(self.signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def reason(self) -> str:
        """One phrase for messages: 'interrupted (Ctrl-C)', 'stopped by SIGTERM'."""
        return "interrupted (Ctrl-C)" if self.signum == signal.SIGINT else f"stopped by {self.name}"


def answered() -> None:
    """The stop signal being answered has been (a stopped run's outputs are written):
    the next one raises again."""
    _stopping.clear()


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def as_stopped(exc: KeyboardInterrupt) -> Stopped:
    """A Stopped for any KeyboardInterrupt (a plain one is Python's own Ctrl-C)."""
    return exc if isinstance(exc, Stopped) else Stopped(signal.SIGINT)


_stopping: list[int] = []  # the stop signal being answered, if any
_deferring: list[int] = []  # one entry per deferred() block the main thread is in
_deferred: list[int] = []  # the stop signal that came inside one, answered on leaving it


def _raise(signum, _frame):
    """The first stop signal raises Stopped; those after it are ignored, so that a second
    Ctrl-C does not cut short the writing of what the first one saved."""
    if _stopping:
        return
    if _deferring:
        if not _deferred:
            _deferred.append(signum)
        return
    _stopping.append(signum)
    raise Stopped(signum)


@contextlib.contextmanager
def deferred():
    """A stop signal that comes inside the block is answered on leaving it: for a change
    that must not be cut in half (a node leaving the bus, whose last one out removes the
    channel). Main thread only (the handlers run there); elsewhere a no-op."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring.append(1)
    try:
        yield
    finally:
        _deferring.pop()
        if not _deferring and _deferred:
            signal.raise_signal(_deferred.pop())  # the handler now in place answers it


@contextlib.contextmanager
def stop_on_signals(signals=STOP_SIGNALS):
    """Within the block, each of `signals` raises Stopped (main thread only; elsewhere a
    no-op): the first raises, later ones are ignored while it is answered. The previous
    handlers come back on leaving it."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {s: signal.signal(s, _raise) for s in signals}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        _stopping.clear()
        _deferred.clear()


def prctl(option: int, arg: int | bytes) -> int:
    """Linux prctl(option, arg): 0 on success, -1 where refused or not Linux."""
    try:
        # the process's own symbols, libc's among them (find_library would run ldconfig)
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(option, arg, 0, 0, 0))
    except (OSError, AttributeError):
        return -1


def exit_with_parent() -> bool:
    """In a node started by `hil run`: SIGTERM when the parent dies (PR_SET_PDEATHSIG),
    and at once if it already has. True if the parent is watched so."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not parent.isdigit():
        return False
    if prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM)) != 0:
        return False
    if os.getppid() != int(parent):  # it died before the prctl: nobody will signal us
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def parent_gone() -> bool:
    """True in a node started by `hil run` whose host has died."""
    parent = os.environ.get(PARENT_ENV)
    return bool(parent) and parent.isdigit() and os.getppid() != int(parent)
