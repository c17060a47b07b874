"""The node processes of a bus run, forked from one launcher process.

Each node process of a run (firmware, plant) would import numpy, python-can, numba and
the drive and start numba (the first compiled call: 0.75 s) before its first tick,
about 1.5 s of CPU each: with the host doing as much beside them, most of a run's
start-up on the 2-core machine. The launcher does that work once: a process of its own
(hil.launcher_process), started before the host loads anything heavy (`hil run` starts
it as it parses its arguments), it gets ready while the host loads the scenario, then,
on request, loads the scenario, loads every kernel (the nodes' warm-up tick) and forks
one process per node, each of which runs the `hil ROLE ...` command (hil.cli.main) on
the state it inherited, and exits.

The nodes are the host's own children from then on: the host is the child subreaper
while a launcher of its runs, so the forked nodes pass to it when the launcher exits
(prctl PR_SET_CHILD_SUBREAPER); it reaps them, reads their exit codes and signals them
as processes it started itself (`AdoptedProcess`, subprocess.Popen's interface), and
the nodes' parent-death signal is the host's (hil.stop_signals.exit_with_parent).
Ours rather than multiprocessing's forkserver: a forkserver's children stay its own
(their exit codes relayed, their parent the server), it preloads modules only (not
numba's start-up nor a scenario's kernels), and it is a process-wide singleton shared
with the user's own use of multiprocessing.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from hil.errors import NodeError
from hil.stop_signals import PARENT_ENV, prctl

PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h
# the launcher's process: BLAS without a thread pool (the nodes do no linear algebra, and
# the launcher forks single-threaded)
LAUNCHER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

_subreaping = [0]  # launchers of this process that may still fork: it is the subreaper meanwhile
_subreaping_lock = threading.Lock()
_prestarted: list = []  # a launcher started ahead of its run (`prestart`)


def _subreaper(on: bool) -> None:
    """Count a launcher in (on) or out; the process is the child subreaper while any is."""
    with _subreaping_lock:
        if not on:
            _subreaping[0] -= 1
            if _subreaping[0] == 0:
                prctl(PR_SET_CHILD_SUBREAPER, 0)
            return
        if _subreaping[0] == 0 and prctl(PR_SET_CHILD_SUBREAPER, 1) != 0:
            raise NodeError("cannot start the node processes: prctl(PR_SET_CHILD_SUBREAPER) "
                            "refused, the host could not wait for its nodes")
        _subreaping[0] += 1


class AdoptedProcess:
    """A node forked by the launcher, a child of this process since the launcher exited:
    the part of subprocess.Popen's interface the runners use (poll, wait, terminate,
    kill, returncode, pid, stdout, stderr)."""

    def __init__(self, pid: int, stdout, stderr):
        self.pid = pid
        self.stdout, self.stderr = stdout, stderr
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped by other code (a waitpid(-1)): its exit
                # code is lost, and taken for a failure once the process is gone
                if not _exists(self.pid):
                    self.returncode = 1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = 0.0005
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"node {self.pid}", timeout)
            time.sleep(pause)
            pause = min(2 * pause, 0.02)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class NodeLauncher:
    """The launcher process (`python -m hil.launcher_process`), started at once; `launch`
    asks it for the node processes, `adopt` takes them over once it has forked them."""

    def __init__(self):
        _subreaper(True)
        self._host_end, launcher_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        env = dict(os.environ, **LAUNCHER_ENV, **{PARENT_ENV: str(os.getpid())})
        try:
            # its own session: a Ctrl-C of the terminal reaches the host only, which stops
            # the nodes itself; HIL_PARENT_PID: it ends if the host dies (hil.stop_signals)
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "hil.launcher_process", str(launcher_end.fileno())],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                pass_fds=(launcher_end.fileno(),), start_new_session=True, env=env)
        except BaseException:
            _subreaper(False)
            self._host_end.close()
            raise
        finally:
            launcher_end.close()
        self._pending: list[tuple[str, int, int]] = []  # (role, stdout, stderr) read ends
        self._done = False
        self._adopted: dict | NodeError | None = None

    def launch(self, scenario, nodes: dict[str, list[str]]) -> None:
        """Ask for one process per node: role -> its `hil` arguments (hil.run.node_args).
        Returns at once; the launcher loads `scenario`'s kernels and forks meanwhile."""
        fds, self._pending = [], []
        for role in nodes:
            out_r, out_w = os.pipe()
            err_r, err_w = os.pipe()
            self._pending.append((role, out_r, err_r))
            fds += [out_w, err_w]
        request = {"scenario": str(scenario.path or scenario.name), "overrides": list(scenario.overrides),
                   "nodes": [[role, argv] for role, argv in nodes.items()]}
        try:
            socket.send_fds(self._host_end, [json.dumps(request).encode() + b"\n"], fds)
        except OSError as exc:  # the launcher died before it was asked
            self._pending_close()
            raise NodeError(f"the node launcher failed: {self._error() or exc}") from None
        finally:
            for fd in fds:
                os.close(fd)

    def adopt(self, timeout: float) -> dict[str, AdoptedProcess]:
        """The node processes, role -> AdoptedProcess, once the launcher has forked them
        and exited (they are then this process's children); NodeError if it failed.
        Again: the same answer."""
        if self._adopted is None:
            try:
                self._adopted = self._take(timeout)
            except NodeError as exc:
                self._adopted = exc
        if isinstance(self._adopted, NodeError):
            raise self._adopted
        return self._adopted

    def _take(self, timeout: float) -> dict[str, AdoptedProcess]:
        self._host_end.settimeout(timeout)  # 0: what was sent already
        reply = b""
        try:
            while not reply.endswith(b"\n"):
                chunk = self._host_end.recv(4096)
                if not chunk:
                    break
                reply += chunk
        except (socket.timeout, OSError):
            pass
        try:
            pids = json.loads(reply) if reply.endswith(b"\n") else None
        except ValueError:
            pids = None
        try:
            self.proc.wait(timeout)  # its children pass to us as it exits
        except subprocess.TimeoutExpired:
            pass
        self.close()
        if not isinstance(pids, dict) or set(pids) != {role for role, _, _ in self._pending}:
            self._pending_close()
            cause = self._error() or f"no node processes within {timeout:g} s"
            raise NodeError(f"the node launcher failed: {cause}")
        return {role: AdoptedProcess(int(pids[role]), os.fdopen(out_r, "rb"), os.fdopen(err_r, "rb"))
                for role, out_r, err_r in self._pending}

    def abandon(self) -> dict[str, AdoptedProcess]:
        """For a run that ends early (an error, Ctrl-C): the node processes if they were
        forked (to be stopped), else none; the launcher is stopped. It cannot stop between
        its first fork and its sending the pids (hil.launcher_process), so the nodes it
        leaves are the ones it names."""
        if self._adopted is None:
            if self.proc.poll() is None:
                self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            try:
                self._adopted = self._take(0.0)  # what it sent before it ended
            except NodeError:
                self._adopted = NodeError("the node processes were stopped before the run took them")
        return self._adopted if isinstance(self._adopted, dict) else {}

    def close(self) -> None:
        """No more launches: the launcher (if it still runs) ends, and this process stops
        being the subreaper when no other launcher of it runs."""
        if self._done:
            return
        self._done = True
        self._host_end.close()  # an unused launcher ends on the closed socket
        if self.proc.poll() is None:
            try:
                self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        _subreaper(False)

    def _pending_close(self) -> None:
        for _, out_r, err_r in self._pending:
            for fd in (out_r, err_r):
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._pending = []

    def _error(self) -> str:
        """The last line the launcher wrote to stderr (once it has ended)."""
        if self.proc.poll() is None:
            return ""
        lines = self.proc.stderr.read().decode(errors="replace").strip().splitlines()
        return lines[-1].strip() if lines else (f"exit code {self.proc.returncode}"
                                                if self.proc.returncode else "")


def prestart() -> None:
    """Start a launcher now, for the bus run this process is about to make (`hil run`,
    before it loads the scenario): it gets ready while the host does."""
    if not _prestarted:
        _prestarted.append(NodeLauncher())


def launcher() -> NodeLauncher:
    """The prestarted launcher if there is one, else a new one."""
    return _prestarted.pop() if _prestarted else NodeLauncher()
