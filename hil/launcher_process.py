"""The node launcher's process: `python -m hil.launcher_process FD` (hil.node_launcher).

It imports what every node needs and starts numba while the host loads the scenario,
then reads one request from its socket (FD): the scenario, and for each node its role,
its `hil` arguments and the write ends of its stdout and stderr pipes. It loads the
scenario, warms both sides up once (every kernel loaded, as each node's own warm-up
would load them), forks one process per node, sends the host their pids and exits: the
nodes pass to the host, the child subreaper. A node process waits for that, names
itself (`hil firmware`, `hil plant`: /proc/PID/comm) and runs `hil ROLE ARGS` as the
command does (hil.cli.main: the same one-line errors and exit codes).
"""
from __future__ import annotations

import gc
import json
import os
import signal
import socket
import sys
import time
import traceback

STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
PR_SET_NAME = 15  # linux/prctl.h: the process's name (/proc/PID/comm, 15 bytes)
ADOPTION_WAIT_S = 10.0  # [s] for the launcher to exit and the node to pass to the host
MAX_REQUEST = 1 << 20  # [bytes]


def _request(sock: socket.socket) -> tuple[dict | None, list[int]]:
    """The host's request and the pipe ends that came with it; (None, []) once the host
    has closed the socket without asking (a run that did not get as far)."""
    data, fds, _flags, _addr = socket.recv_fds(sock, MAX_REQUEST, 64)
    while data and not data.endswith(b"\n"):
        chunk = sock.recv(MAX_REQUEST)
        if not chunk:
            break
        data += chunk
    if not data.endswith(b"\n"):
        for fd in fds:
            os.close(fd)
        return None, []
    return json.loads(data), fds


def _node(role: str, argv: list[str], out_fd: int, err_fd: int, inherited: list[int],
          launcher: int) -> None:
    """The forked node: its own stdout and stderr, adopted by the host, then `hil ROLE`.
    Never returns."""
    code = 1
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        os.setsid()  # a session of its own, as a process `hil run` started: the scheduler
        # gives each session its share of the CPU (autogroup), and the node its own
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd in (null, out_fd, err_fd, *inherited):
            os.close(fd)
        from hil.stop_signals import prctl

        prctl(PR_SET_NAME, f"hil {role}".encode())
        deadline = time.monotonic() + ADOPTION_WAIT_S
        # the host's parent-death signal and checks (hil.stop_signals) are for its child;
        # the launcher (`launcher`, its pid taken before the fork) may have exited already
        while os.getppid() == launcher and time.monotonic() < deadline:
            time.sleep(0.0005)
        from hil.cli import main

        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)  # the launcher's interpreter is not the node's to finalise


def main(fd: int) -> int:
    from hil.stop_signals import exit_with_parent

    exit_with_parent()  # the host died: nothing to launch for
    sock = socket.socket(fileno=fd)
    from hil.cli import build_parser
    from hil.nodes.node_main import warm_up
    from hil.scenario import load_scenario
    from firmware import clock

    build_parser()  # the command modules a node's `hil ROLE` imports
    clock.calibrate()  # numba's start-up: its first compiled call
    request, fds = _request(sock)
    if request is None:
        return 0
    try:
        warm_up(load_scenario(request["scenario"], request["overrides"]))
    except Exception:  # each node meets the same error and reports it, in one line
        pass
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    gc.freeze()  # the collector of a node leaves the inherited objects' pages shared
    # no stop signal between the first fork and the host's having the pids: a launcher
    # stopped (the run abandoned) leaves either no node or nodes the host knows of
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    pids, launcher = {}, os.getpid()
    for n, (role, argv) in enumerate(request["nodes"]):
        out_fd, err_fd = fds[2 * n], fds[2 * n + 1]
        pid = os.fork()
        if pid == 0:
            _node(role, argv, out_fd, err_fd, [sock.fileno(), *(f for f in fds if f not in (out_fd, err_fd))],
                  launcher)
        pids[role] = pid
    for f in fds:
        os.close(f)
    sock.sendall(json.dumps(pids).encode() + b"\n")
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    return 0


if __name__ == "__main__":
    code = main(int(sys.argv[1]))
    sys.stderr.flush()
    # at once: the nodes pass to the host as it exits, and the interpreter's finalisation
    # (numba's and LLVM's objects) would keep them from it for a moment
    os._exit(code)
