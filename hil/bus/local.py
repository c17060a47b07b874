"""The "local bus": a python-can interface with the semantics of a SocketCAN vcan domain.

Part of the harness's bus layer (`hil/bus/`). Where the kernel has no AF_CAN (containers,
CI, macOS) the plant node, the firmware node and any python-can tool (candump-like
loggers, `python -m can.viewer`...) meet here instead of on `vcan0`. It is registered as
python-can's ``hil_local`` interface (entry point in pyproject.toml), so any python-can
program opens it with::

    bus = can.Bus(interface="hil_local", channel="NAME")

Semantics (those of a vcan broadcast domain, for the processes of one user on one host):

- every node on channel NAME receives every frame any other node sends on NAME, its own
  only with ``receive_own_messages=True`` (then with ``is_rx=False``);
- in order, none lost: every receiver gets each sender's frames in the order they were
  sent. With ``total_order=True`` (give it to every node of the channel) the senders'
  fan-outs are serialised by the channel lock, as the wire serialises frames, so every
  receiver sees the same single order; the cost: a node that answers a frame at once
  often finds the lock still held by its sender (ping-pong round trip measured 11.7 us
  against 10.8 us lock-free), and flock is not fair, so a sender that floods without
  pause can keep the others waiting. Without it, a third node may see two causally
  related frames of two senders swapped if the first sender is preempted in the middle
  of its fan-out.
- classic and CAN FD frames (up to 64 bytes, BRS and ESI flags), standard and extended
  IDs, remote and error frames are carried bit-exactly; a node opened with ``fd=False``
  neither sends nor receives FD frames (as a SocketCAN socket without CAN_RAW_FD_FRAMES);
- ``send(msg, timeout)`` blocks while a receiver's queue is full (backpressure, never
  loss) and raises ``can.CanOperationError`` when ``timeout`` expires (None: wait for
  ever). While it waits it keeps draining its own receive queue into memory (up to
  ``max_backlog`` frames), so two nodes that flood each other cannot deadlock. On a
  timeout the frame may already have reached some of the other nodes (so a retry may
  deliver it twice to those).
- ``recv`` polls for ``busy_poll`` seconds (default 50 us) before it sleeps in the kernel:
  on a virtual machine waking a sleeping vCPU costs tens of microseconds per frame, which
  would dominate a lock-step exchange. ``busy_poll=0`` never spins.
- a sender blocked on a node of its own process moves that node's waiting frames into
  the node's memory backlog, so one thread may play several nodes without reading
  between sends (up to ``max_backlog`` frames per node, default 250,000).
- join: a node receives exactly the frames whose send starts after its constructor has
  returned. Leave: ``shutdown()`` (or process death) removes the node.
- filters (``can_filters``, ``set_filters``) act at the senders, as SocketCAN's
  CAN_RAW_FILTER acts in the kernel: a frame no filter of a node matches is never queued
  for it, so a node that listens to a few IDs (a host that needs the 1 kHz frames only)
  neither costs the senders a send per frame nor holds them up with a full queue. They
  take effect for the frames sent after the senders' next re-scan (a ``set_filters``
  bumps the generation); ``recv`` applies them once more, as python-can does.

Mechanism: a per-user directory that only the user can enter (mode 0700; we refuse one
that is owned by someone else or open to others), one subdirectory per channel, in it one
Unix-domain datagram socket per node, ``<pid>-<token>.sock``, its filters, if any, in ``<pid>-<token>.filters`` (JSON), plus ``.lock`` (flock: the
channel lock) and ``.generation`` (a u64, mmap-shared, bumped under the lock whenever a
node joins or leaves; every membership change happens under the lock). A sender reads the
generation (a memory read), re-scans the directory only if it has changed (no per-frame
directory scan), and sends the datagram to every other node through a socket connected
to it (holding the lock meanwhile only with ``total_order``). The fan-out serves first the node
this one last heard from: in a request/answer exchange that is the node waiting for the
frame, so the other receivers' sends (a recording host) are off its critical path. Linux blocks a datagram
sender while the receiver's queue is full (net.unix.max_dgram_qlen); we wait on
poll(POLLOUT) of the connected socket. A peer whose process has died gives ECONNREFUSED,
and a send on that socket after it ENOTCONN (the kernel disconnects it from the dead
peer: a compiled loop's refused send, finished in Python): its socket file is removed
(also when found during a re-scan).

Datagram: a 16-byte header (magic "HC", version, 0, sender token u32, timestamp f64 [s],
the sender's time.time()) then SocketCAN's 72-byte ``struct canfd_frame``
(can_id u32 with CAN_EFF_FLAG/CAN_RTR_FLAG/CAN_ERR_FLAG, len u8, flags u8 with
CANFD_BRS/CANFD_ESI/CANFD_FDF, 2 reserved, data[64]), all little-endian (SocketCAN's own
layout on x86 and little-endian ARM).

Directory: ``base_dir`` argument, else $HIL_CAN_DIR, else $XDG_RUNTIME_DIR/hil-can, else
/tmp/hil-can-<uid>.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import mmap
import os
import re
import secrets
import select
import socket
import stat
import struct
import threading
import time
import weakref
from collections import deque
from typing import Any, Optional

import can
from can import BusABC, CanOperationError, Message
from can.bus import CanProtocol

from hil.stop_signals import deferred

# SocketCAN constants (linux/can.h)
CAN_EFF_FLAG = 0x80000000  # extended frame format
CAN_RTR_FLAG = 0x40000000  # remote transmission request
CAN_ERR_FLAG = 0x20000000  # error frame
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x000007FF
CANFD_BRS = 0x01  # bit rate switch
CANFD_ESI = 0x02  # error state indicator
CANFD_FDF = 0x04  # this is an FD frame
CANFD_MAX_DLEN = 64
CAN_MAX_DLEN = 8

MAGIC = b"HC"
VERSION = 1
# header: magic 2s, version u8, reserved u8, sender token u32, timestamp f64 [s];
# canfd_frame: can_id u32, len u8, flags u8, res0 u8, res1 u8, data 64s
DATAGRAM = struct.Struct("<2sBBId" "IBBBB64s")
DATAGRAM_SIZE = DATAGRAM.size  # 88 bytes
HEAD = struct.Struct("<2sBBIdIBBBB")  # everything before canfd_frame.data
_RAW_FIELDS = struct.Struct("<I8xIBB")  # from offset 4: sender token, (timestamp), can_id, len, flags
HEADER_SIZE = 16
DATA_OFFSET = HEADER_SIZE + 8  # start of canfd_frame.data
assert DATAGRAM_SIZE == HEADER_SIZE + 72

SOCKET_SUFFIX = ".sock"
FILTERS_SUFFIX = ".filters"
LOCK_NAME = ".lock"
GENERATION_NAME = ".generation"
SUN_PATH_MAX = 107  # sizeof(sun_path) - 1 on Linux
CHANNEL_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,47}")  # short: sun_path holds 107 bytes
# Frames a blocked sender may hold in memory from its own queue before it stops draining
# (then backpressure propagates to whoever sends to it).
MAX_BACKLOG = 250_000
# [s] recv() polls this long before it sleeps in the kernel. On a virtual machine a
# sleeping vCPU takes tens of microseconds to wake (measured here: 68 us ping-pong round
# trip without it, 4 us with it, raw sockets), so a lock-step partner that answers
# within this window is caught while we are still awake.
DEFAULT_BUSY_POLL = 50e-6

# This process's open nodes by socket file name: a sender blocked on a full queue of a
# node of its own process drains that queue itself (one thread may play several nodes).
_NODES_OF_THIS_PROCESS: "weakref.WeakValueDictionary[str, LocalBus]" = weakref.WeakValueDictionary()


def default_base_dir() -> str:
    """The per-user directory that holds the channels (not created here)."""
    env = os.environ.get("HIL_CAN_DIR")
    if env:
        return env
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return os.path.join(runtime, "hil-can")
    return f"/tmp/hil-can-{os.getuid()}"


def check_private_dir(path: str) -> None:
    """Raise CanInitializationError unless `path` is a real directory of ours, mode 0700-ish."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise can.CanInitializationError(f"hil_local: directory {path} does not exist") from None
    if stat.S_ISLNK(st.st_mode):
        raise can.CanInitializationError(f"hil_local: refusing {path}: it is a symbolic link")
    if not stat.S_ISDIR(st.st_mode):
        raise can.CanInitializationError(f"hil_local: refusing {path}: not a directory")
    if st.st_uid != os.getuid():
        raise can.CanInitializationError(
            f"hil_local: refusing {path}: owned by uid {st.st_uid}, not by you (uid {os.getuid()})"
        )
    if st.st_mode & 0o077:
        raise can.CanInitializationError(
            f"hil_local: refusing {path}: mode {stat.S_IMODE(st.st_mode):04o} lets other users in "
            f"(needs 0700; fix with chmod 700 {path})"
        )


def ensure_private_dir(path: str) -> bool:
    """Create `path` with mode 0700 if missing, then check it is private. True if created."""
    created = False
    try:
        os.mkdir(path, 0o700)
        created = True
    except FileExistsError:
        pass
    except FileNotFoundError:
        raise can.CanInitializationError(f"hil_local: cannot create {path}: parent missing") from None
    check_private_dir(path)
    return created


def _pid_alive(socket_name: str) -> bool:
    """Whether the process named in a socket file name (``<pid>-<token>.sock``) exists."""
    try:
        os.kill(int(socket_name.split("-", 1)[0]), 0)
    except ValueError:
        return True  # not one of ours: leave it alone
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


EXITING_WAIT_S = 1.0  # [s] at most, for the sockets of a process on its way out to close


def _answers(path: str, name: str) -> bool:
    """True if the node socket at `path` (named `name`) is a live node's; a dead one's
    (connect() refused) is removed. A process whose main thread has exited (state Z,
    the others still ending: a host killed with SIGKILL, whose kernel sends its nodes
    their SIGTERM as soon as the thread that started them is gone) still holds its
    sockets open for a moment: it is waited for, up to EXITING_WAIT_S."""
    deadline = time.monotonic() + EXITING_WAIT_S
    while True:
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            probe.connect(path)
        except ConnectionRefusedError:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
            return False
        except FileNotFoundError:
            return False
        finally:
            probe.close()
        if not _exiting(name.split("-", 1)[0]) or time.monotonic() > deadline:
            return True
        time.sleep(0.01)


def _exiting(pid: str) -> bool:
    """True if process `pid`'s main thread has exited (/proc: zombie or dead)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state in (b"Z", b"X")


def _remove_channel_if_dead(directory: str) -> bool:
    """Remove a channel with no live node (the caller holds its lock). True if removed.

    A socket file whose connect() is refused belongs to a dead process and is removed.
    """
    with os.scandir(directory) as entries:
        names = [e.name for e in entries if e.name.endswith(SOCKET_SUFFIX)]
    for name in names:
        if _answers(os.path.join(directory, name), name):
            return False  # a live node remains
    with os.scandir(directory) as entries:
        leftovers = [e.name for e in entries if e.name.endswith(FILTERS_SUFFIX)]
    for name in leftovers + [GENERATION_NAME, LOCK_NAME]:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(os.path.join(directory, name))
    try:
        os.rmdir(directory)
    except OSError:  # a joiner created a file meanwhile: the channel lives on
        return False
    return True


def remove_dead_channels(base_dir: Optional[str] = None) -> list[str]:
    """Remove the channels every node of which has died (SIGKILL leaves them behind).

    Called when a node creates a new channel, so that one run per channel does not pile
    up directories. Returns the names removed.
    """
    base = base_dir or default_base_dir()
    removed = []
    try:
        entries = [e for e in os.scandir(base) if e.is_dir(follow_symlinks=False) and CHANNEL_NAME.fullmatch(e.name)]
    except FileNotFoundError:
        return removed
    for entry in entries:
        try:
            names = [n for n in os.listdir(entry.path) if n.endswith(SOCKET_SUFFIX)]
        except FileNotFoundError:
            continue
        if not names or any(_pid_alive(n) for n in names):
            continue  # empty: a joiner is just creating it; else a node may live
        try:
            lock_fd = os.open(os.path.join(entry.path, LOCK_NAME), os.O_RDWR | os.O_CLOEXEC)
        except FileNotFoundError:
            continue
        try:
            fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(lock_fd)
            continue  # somebody is working in it: not dead
        try:
            if os.stat(os.path.join(entry.path, LOCK_NAME)).st_ino == os.fstat(lock_fd).st_ino \
                    and _remove_channel_if_dead(entry.path):
                removed.append(entry.name)
        except FileNotFoundError:
            pass
        finally:
            os.close(lock_fd)
    return removed


def channel_dir(channel: str, base_dir: Optional[str] = None) -> str:
    """The directory of one channel (validates the channel name)."""
    if not isinstance(channel, str) or not CHANNEL_NAME.fullmatch(channel):
        raise ValueError(
            f"hil_local: bad channel name {channel!r} (use 1-48 letters, digits, '_', '-', '.', "
            "not starting with '.' or '-')"
        )
    return os.path.join(base_dir or default_base_dir(), channel)


def _compile_filters(filters) -> tuple:
    """python-can filters -> ((can_id, can_mask, extended or None), ...), checked."""
    out = []
    for f in filters:
        try:
            can_id, can_mask = int(f["can_id"]), int(f["can_mask"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"hil_local: a filter needs integer 'can_id' and 'can_mask', got {f!r}") from None
        extended = f.get("extended")
        out.append((can_id, can_mask, None if extended is None else bool(extended)))
    return tuple(out)


def _read_filters(path: str) -> Optional[tuple]:
    """A peer's published filters, or None (it takes every frame)."""
    try:
        with open(path) as f:
            return tuple((int(a), int(b), None if c is None else bool(c)) for a, b, c in json.load(f))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError):
        return None  # unreadable: deliver everything rather than lose frames


def _accepts(filters: tuple, raw_id: int) -> bool:
    """Whether a frame of SocketCAN-style `raw_id` passes python-can `filters` (any one)."""
    extended = bool(raw_id & CAN_EFF_FLAG)
    arbitration_id = raw_id & (CAN_EFF_MASK if extended else CAN_SFF_MASK)
    for can_id, can_mask, ext in filters:
        if ext is not None and ext != extended:
            continue
        if (can_id ^ arbitration_id) & can_mask == 0:
            return True
    return False


def _dead_peer(error: OSError) -> bool:
    """Whether a send's error says its peer's process is gone: refused or reset, a broken
    pipe, or ENOTCONN (sent again on a socket the kernel disconnected from the dead peer)."""
    return isinstance(error, (ConnectionRefusedError, ConnectionResetError, BrokenPipeError)) \
        or error.errno == errno.ENOTCONN


class LocalBus(BusABC):
    """A python-can bus on a local channel (see the module docstring for the semantics)."""

    def __init__(
        self,
        channel: Any = None,
        can_filters: Optional[can.typechecking.CanFilters] = None,
        receive_own_messages: bool = False,
        fd: bool = True,
        total_order: bool = False,
        busy_poll: float = DEFAULT_BUSY_POLL,
        max_backlog: int = MAX_BACKLOG,
        base_dir: Optional[str] = None,
        **kwargs: Any,
    ) -> None:
        if channel is None or channel == "":
            raise ValueError("hil_local: a channel name is required, e.g. can.Bus(interface='hil_local', channel='run1')")
        self.channel = str(channel)
        self._dir = channel_dir(self.channel, base_dir)
        self._base_dir = os.path.dirname(self._dir)
        self.receive_own_messages = bool(receive_own_messages)
        self.fd = bool(fd)
        self.total_order = bool(total_order)
        self.busy_poll = float(busy_poll)  # [s]
        if not 0.0 <= self.busy_poll <= 0.1:
            raise ValueError(f"hil_local: busy_poll must be within [0, 0.1] s, got {busy_poll!r}")
        self.max_backlog = int(max_backlog)  # [frames] held in memory while a send waits
        if self.max_backlog < 0:
            raise ValueError(f"hil_local: max_backlog must be >= 0, got {max_backlog!r}")
        self._can_protocol = CanProtocol.CAN_FD if self.fd else CanProtocol.CAN_20
        self.channel_info = f"hil local bus channel {self.channel}"

        self._token = secrets.randbits(32)
        self._name = f"{os.getpid()}-{self._token:08x}{SOCKET_SUFFIX}"
        self._path = os.path.join(self._dir, self._name)
        if len(os.fsencode(self._path)) > SUN_PATH_MAX:
            raise ValueError(
                f"hil_local: socket path {self._path} is longer than {SUN_PATH_MAX} bytes "
                "(use a shorter channel name or base directory)"
            )
        ensure_private_dir(self._base_dir)

        self._tx_lock = threading.Lock()  # one sender at a time within this process
        # one reader of the socket/backlog at a time; re-entrant for a compiled loop's
        # thread, which holds it while the loop reads the socket itself (hand_reading_over)
        self._rx_lock = threading.RLock()
        self._backlog: deque[bytes] = deque()  # frames drained from our socket while blocked
        self._peers: list[tuple[str, socket.socket]] = []  # (socket file name, connected socket)
        self._peer_filters: dict[str, tuple] = {}  # socket file name -> its filters (filtering peers only)
        self._own_filters: Optional[tuple] = None  # ours, as _accepts() takes them
        self._heard_token = -1      # sender token of the last frame received
        self._heard_suffix = ""     # its socket file name's ending: "-<token>.sock"
        self._generation_seen = -1
        self._rcvtimeo: Optional[float] = -1.0  # SO_RCVTIMEO currently set (-1: unknown)
        self._poll = select.poll()
        self._sock: Optional[socket.socket] = None
        self._lock_fd = -1
        self._holding_lock = False  # True while this node holds the channel lock

        self._join()
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # ---------------------------------------------------------------- join and leave

    def _join(self) -> None:
        """Open the channel (creating it if needed) and bind our socket under the lock."""
        for _attempt in range(100):
            if ensure_private_dir(self._dir):  # a new channel: tidy up the dead ones
                remove_dead_channels(self._base_dir)
            try:
                lock_fd = os.open(os.path.join(self._dir, LOCK_NAME), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            except FileNotFoundError:
                continue  # the last node removed the channel meanwhile: start again
            fcntl.flock(lock_fd, fcntl.LOCK_EX)
            # The last node leaving unlinks .lock: make sure ours is still the live one.
            try:
                live = os.stat(os.path.join(self._dir, LOCK_NAME)).st_ino == os.fstat(lock_fd).st_ino
            except FileNotFoundError:
                live = False
            if not live:
                os.close(lock_fd)
                continue
            self._lock_fd = lock_fd
            try:
                self._open_generation()
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                sock.setblocking(True)
                sock.bind(self._path)
                self._sock = sock
                self._poll.register(sock.fileno(), select.POLLIN)
                self._bump_generation()
                self._rescan()
                _NODES_OF_THIS_PROCESS[self._name] = self
            except BaseException:
                self._release_resources()
                raise
            finally:
                if self._lock_fd >= 0:
                    fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            return
        raise can.CanInitializationError(f"hil_local: could not join channel {self.channel} (it kept vanishing)")

    def _open_generation(self) -> None:
        fd = os.open(os.path.join(self._dir, GENERATION_NAME), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            if os.fstat(fd).st_size < 8:
                os.ftruncate(fd, 8)
            self._generation_map = mmap.mmap(fd, 8)
        finally:
            os.close(fd)
        self._generation = memoryview(self._generation_map).cast("Q")

    def _bump_generation(self) -> None:
        """Tell every node to re-scan the channel (caller holds the channel lock)."""
        self._generation[0] = (self._generation[0] + 1) & 0xFFFFFFFFFFFFFFFF

    def _rescan(self) -> None:
        """Connect to every node's socket; drop the gone, remove stale (caller holds the lock)."""
        self._generation_seen = self._generation[0]
        current = dict(self._peers)
        peers: list[tuple[str, socket.socket]] = []
        peer_filters: dict[str, tuple] = {}
        removed_stale = False
        with os.scandir(self._dir) as entries:
            names = sorted(e.name for e in entries if e.name.endswith(SOCKET_SUFFIX))
        for name in names:
            if name == self._name and not self.receive_own_messages:
                continue
            sock = current.pop(name, None)
            if sock is None:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                try:
                    sock.connect(os.path.join(self._dir, name))
                except ConnectionRefusedError:  # nobody bound: its process died
                    sock.close()
                    self._remove_stale(name)
                    removed_stale = True
                    continue
                except FileNotFoundError:  # left meanwhile
                    sock.close()
                    continue
                sock.setblocking(True)  # we pass MSG_DONTWAIT per send and poll ourselves
            peers.append((name, sock))
            filters = _read_filters(os.path.join(self._dir, name[:-len(SOCKET_SUFFIX)] + FILTERS_SUFFIX))
            if filters is not None:
                peer_filters[name] = filters
        for sock in current.values():
            sock.close()
        self._peers = peers
        self._peer_filters = peer_filters
        if removed_stale:
            self._bump_generation()
            self._generation_seen = self._generation[0]

    def _remove_stale(self, name: str) -> None:
        for file_name in (name, name[:-len(SOCKET_SUFFIX)] + FILTERS_SUFFIX):
            try:
                os.unlink(os.path.join(self._dir, file_name))
            except FileNotFoundError:
                pass

    def _apply_filters(self, filters) -> None:
        """Publish our filters to the senders (see the module docstring): BusABC's hook."""
        self._own_filters = None if not filters else _compile_filters(filters)
        if self._sock is None:
            return
        path = self._path[:-len(SOCKET_SUFFIX)] + FILTERS_SUFFIX
        with self._tx_lock, self._channel_locked(None):
            if self._own_filters is None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
            else:
                tmp = path + ".tmp"
                with open(tmp, "w") as f:
                    json.dump([list(f_) for f_ in self._own_filters], f)
                os.replace(tmp, path)
            self._bump_generation()

    def _drop_peer(self, name: str, sock: socket.socket, deadline: Optional[float]) -> None:
        """A peer refused a frame: its process is gone. Remove its socket file."""
        sock.close()
        self._peers = [(n, s) for (n, s) in self._peers if n != name]
        with self._channel_locked(deadline):
            self._remove_stale(name)
            before = self._generation[0]
            self._bump_generation()
            if self._generation_seen == before:  # else a change we have not seen is pending
                self._generation_seen = self._generation[0]

    @contextlib.contextmanager
    def _channel_locked(self, deadline: Optional[float]):
        """Hold the channel lock for a membership change (re-entrant within this node)."""
        if self._holding_lock:
            yield
            return
        self._acquire_channel(deadline)
        try:
            yield
        finally:
            self._release_channel()

    def shutdown(self) -> None:
        """Leave the channel: remove our socket, and the channel directory if we were last."""
        if self._is_shutdown:
            return
        super().shutdown()
        with deferred(), self._tx_lock:  # a stop signal must not cut the leaving in half
            if self._sock is None:
                return
            try:
                self._acquire_channel(deadline=None)
            except OSError:
                self._release_resources()
                return
            try:
                self._remove_stale(self._name)
                self._bump_generation()
                _remove_channel_if_dead(self._dir)
            finally:
                self._release_channel()
                self._release_resources()

    def _release_resources(self) -> None:
        if _NODES_OF_THIS_PROCESS.get(self._name) is self:
            del _NODES_OF_THIS_PROCESS[self._name]
        for _name, sock in self._peers:
            sock.close()
        self._peers = []
        if self._sock is not None:
            try:
                self._poll.unregister(self._sock.fileno())
            except (KeyError, ValueError):
                pass
            self._sock.close()
            self._sock = None
        if getattr(self, "_generation", None) is not None:
            self._generation.release()
            self._generation = None
            try:
                self._generation_map.close()
            except BufferError:  # a compiled loop's view of it still alive: the GC closes it
                pass
        if self._lock_fd >= 0:
            os.close(self._lock_fd)
            self._lock_fd = -1

    # ---------------------------------------------------------------- transmit

    def send(self, msg: Message, timeout: Optional[float] = None) -> None:
        """Send `msg` to every other node; block up to `timeout` [s] (None: for ever)."""
        if self._sock is None:
            raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down")
        datagram = self._pack(msg)
        self._fan_out(datagram, timeout, _RAW_FIELDS.unpack_from(datagram, 4)[1])

    def send_frame(self, can_id: int, data, is_fd: bool = False, bitrate_switch: bool = False,
                   timeout: Optional[float] = None) -> None:
        """Send a standard-ID data frame from its bytes, without a can.Message.

        The same datagram and semantics as send(); for node loops that send tens of
        thousands of frames a second (a can.Message costs 1-3 us to build, about a tenth
        of a lock-step tick's Python). `data`: bytes-like (a uint8 array is fine)."""
        if self._sock is None:
            raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down")
        if not 0 <= can_id <= CAN_SFF_MASK:
            raise ValueError(f"hil_local: standard ID 0x{can_id:X} out of range (11 bits)")
        payload = bytes(data)
        length = len(payload)
        if length > (CANFD_MAX_DLEN if is_fd else CAN_MAX_DLEN):
            kind = "CAN FD" if is_fd else "classic CAN"
            raise ValueError(f"hil_local: {length} data bytes is too long for a {kind} frame (ID 0x{can_id:X})")
        flags = 0
        if is_fd:
            if not self.fd:
                raise ValueError(f"hil_local: CAN FD frame sent on a classic bus (channel {self.channel}, fd=False)")
            flags = CANFD_FDF | (CANFD_BRS if bitrate_switch else 0)
        self._fan_out(DATAGRAM.pack(MAGIC, VERSION, 0, self._token, time.time(), can_id, length,
                                    flags, 0, 0, payload), timeout, can_id)

    def _fan_out(self, datagram: bytes, timeout: Optional[float], can_id: int) -> None:
        """The datagram to every other node (see send)."""
        deadline = None if timeout is None else time.monotonic() + max(0.0, float(timeout))
        with self._tx_lock:
            if self.total_order:
                self._acquire_channel(deadline)
            try:
                if self._generation[0] != self._generation_seen:  # someone joined or left
                    with self._channel_locked(deadline):
                        self._rescan()
                peers = self._peers
                if len(peers) > 1 and self._heard_suffix and not peers[0][0].endswith(self._heard_suffix):
                    self._answer_first(peers)
                self._serve(peers, datagram, can_id, deadline, timeout)
            finally:
                if self.total_order:
                    self._release_channel()

    def _serve(self, peers: list, datagram: bytes, can_id: int, deadline: Optional[float],
               timeout: Optional[float]) -> None:
        """The datagram to each of `peers` that listens to can_id (the fan-out's body)."""
        peer_filters = self._peer_filters
        for name, sock in peers:
            if peer_filters:
                filters = peer_filters.get(name)
                if filters is not None and not _accepts(filters, can_id):
                    continue  # it does not listen to this ID: never queued for it
            try:
                sock.send(datagram, socket.MSG_DONTWAIT)
            except BlockingIOError:
                self._send_blocking(name, sock, datagram, deadline, timeout)
            except OSError as error:
                if not _dead_peer(error):
                    raise
                self._drop_peer(name, sock, deadline)

    def _answer_first(self, peers: list) -> None:
        """Move the node we last heard from to the front of the fan-out.

        In a request/answer exchange (lock-step: PlantSample -> GateCommand) the node that
        waits for this frame is the one that spoke last; serving it first takes the other
        sends (a host that records) off its critical path: one send syscall, ~3-5 us per
        frame. Each receiver still gets each sender's frames in order (the order of a
        fan-out is not observable by any one receiver), and total_order still holds.
        """
        for i, (name, _sock) in enumerate(peers):
            if name.endswith(self._heard_suffix):
                peers.insert(0, peers.pop(i))
                return

    def _pack(self, msg: Message) -> bytes:
        if msg.is_extended_id:
            if not 0 <= msg.arbitration_id <= CAN_EFF_MASK:
                raise ValueError(f"hil_local: extended ID 0x{msg.arbitration_id:X} out of range (29 bits)")
            can_id = msg.arbitration_id | CAN_EFF_FLAG
        else:
            if not 0 <= msg.arbitration_id <= CAN_SFF_MASK:
                raise ValueError(f"hil_local: standard ID 0x{msg.arbitration_id:X} out of range (11 bits)")
            can_id = msg.arbitration_id
        flags = 0
        if msg.is_fd:
            if not self.fd:
                raise ValueError(f"hil_local: CAN FD frame sent on a classic bus (channel {self.channel}, fd=False)")
            flags = CANFD_FDF | (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
        if msg.is_remote_frame:
            can_id |= CAN_RTR_FLAG
            length = msg.dlc
            data = b""
        else:
            data = msg.data
            length = len(data)
        if msg.is_error_frame:
            can_id |= CAN_ERR_FLAG
        if length > (CANFD_MAX_DLEN if msg.is_fd else CAN_MAX_DLEN):
            kind = "CAN FD" if msg.is_fd else "classic CAN"
            raise ValueError(f"hil_local: {length} data bytes is too long for a {kind} frame (ID 0x{msg.arbitration_id:X})")
        return DATAGRAM.pack(MAGIC, VERSION, 0, self._token, time.time(), can_id, length, flags, 0, 0, data)

    def _acquire_channel(self, deadline: Optional[float]) -> None:
        """Take the channel lock; while waiting, keep draining our queue.

        A holder may be blocked sending to us (total_order): we must keep reading, or the
        two of us would wait for each other for ever.
        """
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            self._holding_lock = True
            return
        except BlockingIOError:
            pass
        spins = 0
        while True:
            self._drain_own_queue()
            if deadline is not None and time.monotonic() >= deadline:
                raise CanOperationError(
                    f"hil_local: send timed out waiting for channel {self.channel} "
                    "(another node holds it: its receivers are not reading)"
                )
            spins += 1
            if spins < 20:
                pass  # the holder is most likely running on another core, releasing now
            elif spins < 200:
                os.sched_yield()  # or it is waiting for our core
            else:
                self._poll.poll(1)  # [ms] it is blocked: wake early if a frame comes in to drain
            try:
                fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                self._holding_lock = True
                return
            except BlockingIOError:
                pass

    def _release_channel(self) -> None:
        self._holding_lock = False
        fcntl.flock(self._lock_fd, fcntl.LOCK_UN)

    def _send_blocking(self, name: str, sock: socket.socket, datagram: bytes,
                       deadline: Optional[float], timeout: Optional[float]) -> None:
        """The peer's queue is full: wait for room (draining our own queue meanwhile)."""
        # A node of this very process (pid in its name) cannot read while we wait: drain it.
        same_process = name.startswith(f"{os.getpid()}-")
        peer_node = _NODES_OF_THIS_PROCESS.get(name) if same_process else None
        poller = select.poll()
        poller.register(sock.fileno(), select.POLLOUT)
        own_fd = self._sock.fileno()
        poller.register(own_fd, select.POLLIN)
        while True:
            if peer_node is not None and peer_node._sock is not None:
                peer_node._drain_own_queue()
            try:
                sock.send(datagram, socket.MSG_DONTWAIT)
                return
            except BlockingIOError:
                pass
            except OSError as error:
                if not _dead_peer(error):
                    raise
                self._drop_peer(name, sock, deadline)
                return
            if deadline is None:
                wait_ms = None
            else:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CanOperationError(
                        f"hil_local: send timed out after {timeout} s on channel {self.channel}: "
                        f"node {name} is not reading (its receive queue is full)"
                    )
                wait_ms = left * 1e3
            for fd, _event in poller.poll(wait_ms):
                if fd == own_fd and not self._drain_own_queue():
                    poller.unregister(own_fd)  # backlog full: stop watching our queue

    def _drain_own_queue(self) -> bool:
        """Move waiting frames from our socket into the backlog. False when the backlog is full."""
        if not self._rx_lock.acquire(blocking=False):
            return True  # another thread is reading our socket right now
        try:
            recv = self._sock.recv
            backlog = self._backlog
            while len(backlog) < self.max_backlog:
                try:
                    backlog.append(recv(DATAGRAM_SIZE + 1, socket.MSG_DONTWAIT))
                except BlockingIOError:
                    return True
            return False
        finally:
            self._rx_lock.release()

    # ---------------------------------------------------------------- compiled loops

    def native_view(self, can_ids) -> Optional[dict]:
        """What a compiled node loop (hil.nodes.compiled_io) needs to move datagrams
        itself, or None when this node cannot hand its I/O over (total_order, its own
        receive filters, a classic bus). Frames waiting in the backlog (drained while a
        send waited) are the loop's to take first (`_backlog`, oldest first).

        rx_fd: our socket; token: ours (for the datagrams it builds); generation: the
        channel's generation counter (a uint64 array on the shared map) and seen, the
        one our peer list is of: a loop must hand a send back (`send_rest`) when they
        differ; peer_fds: the peers in fan-out order; accepts[p, i]: peer p listens to
        can_ids[i] (its filters, applied at the sender as in _fan_out)."""
        import numpy as np

        if self._sock is None or self.total_order or self._own_filters is not None or not self.fd:
            return None
        with self._tx_lock:
            if self._generation[0] != self._generation_seen:
                with self._channel_locked(None):
                    self._rescan()
            peers = list(self._peers)
            if len(peers) > 1 and self._heard_suffix and not peers[0][0].endswith(self._heard_suffix):
                self._answer_first(peers)
                self._peers = peers
            accepts = np.ones((len(peers), len(can_ids)), dtype=np.int64)
            for p, (name, _sock) in enumerate(peers):
                filters = self._peer_filters.get(name)
                if filters is not None:
                    accepts[p] = [_accepts(filters, can_id) for can_id in can_ids]
            return {
                "rx_fd": self._sock.fileno(), "token": self._token,
                "generation": np.frombuffer(self._generation_map, dtype=np.uint64, count=1),
                "seen": self._generation_seen,
                "peer_fds": np.array([sock.fileno() for _n, sock in peers], dtype=np.int64),
                "accepts": accepts,
            }

    def hand_reading_over(self) -> None:
        """A compiled loop of this thread reads our socket itself until hand_reading_back:
        no other thread reads or drains it meanwhile (a node of this process waiting to
        send to us would otherwise move frames into the backlog behind the loop's back,
        and the loop would meet them after newer ones). This thread still drains it."""
        self._rx_lock.acquire()

    def hand_reading_back(self) -> None:
        self._rx_lock.release()

    def send_rest(self, datagram, can_id: int, start: int, timeout: Optional[float] = None) -> None:
        """Finish a fan-out a compiled loop began with the peers of its native_view: send
        `datagram` to peers[start:] the way _fan_out does (waiting on a full queue,
        dropping a dead peer); start 0 after a membership change: a whole fan-out."""
        data = bytes(datagram[:DATAGRAM_SIZE])
        if start == 0:
            self._fan_out(data, timeout, can_id)
            return
        deadline = None if timeout is None else time.monotonic() + max(0.0, float(timeout))
        with self._tx_lock:
            self._serve(list(self._peers)[start:], data, can_id, deadline, timeout)

    # ---------------------------------------------------------------- receive

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[Message], bool]:
        sock = self._sock
        if sock is None:
            raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down")
        with self._rx_lock:
            datagram = self._next_datagram(sock, timeout)
        if datagram is None:
            return None, False
        return self._unpack(datagram), False

    def _next_datagram(self, sock: socket.socket, timeout: Optional[float]) -> Optional[bytes]:
        """The next datagram (the backlog's first), None on timeout; holds _rx_lock."""
        if self._backlog:
            return self._backlog.popleft()
        try:
            return self._read_datagram(sock, timeout)
        except OSError as error:
            if self._sock is None:
                raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down") from None
            raise CanOperationError(f"hil_local: receive failed on channel {self.channel}: {error}") from error

    def recv_frame(self, timeout: Optional[float] = None) -> Optional[tuple[int, bytes]]:
        """The next frame as (can_id, data bytes), without a can.Message; None on timeout.

        The same frames, order and waiting (busy_poll, then the kernel) as recv(), for
        node loops that receive tens of thousands of frames a second (a can.Message
        costs 1-3 us to build). `can_id` is the arbitration ID with SocketCAN's flags
        (CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG) left in, so a standard data frame's
        can_id is its ID; FD frames on a classic (fd=False) bus are skipped, as recv()
        skips them. The node's filters apply, as in recv()."""
        sock = self._sock
        if sock is None:
            raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down")
        deadline = None if timeout is None else time.perf_counter() + max(0.0, timeout)
        while True:
            with self._rx_lock:
                datagram = self._next_datagram(sock, timeout)
            if datagram is None:
                return None
            if len(datagram) != DATAGRAM_SIZE or datagram[2] != VERSION or datagram[:2] != MAGIC:
                self._unpack(datagram)  # raises its one-line error
            token, can_id, length, flags = _RAW_FIELDS.unpack_from(datagram, 4)
            if token != self._heard_token:
                self._heard_token = token
                self._heard_suffix = f"-{token:08x}{SOCKET_SUFFIX}"
            if (flags & CANFD_FDF and not self.fd) or (
                    self._own_filters is not None and not _accepts(self._own_filters, can_id)):
                if deadline is not None:
                    timeout = max(0.0, deadline - time.perf_counter())
                continue  # a classic socket does not see FD frames; a filtered-out ID
            if can_id & CAN_RTR_FLAG:
                return can_id, b""
            return can_id, datagram[DATA_OFFSET:DATA_OFFSET + length]

    def _read_datagram(self, sock: socket.socket, timeout: Optional[float]) -> Optional[bytes]:
        try:
            return sock.recv(DATAGRAM_SIZE + 1, socket.MSG_DONTWAIT)  # one syscall when a frame waits
        except BlockingIOError:
            if timeout is not None and timeout <= 0:
                return None
            return self._wait_for_datagram(sock, timeout)

    def _wait_for_datagram(self, sock: socket.socket, timeout: Optional[float]) -> Optional[bytes]:
        """Poll briefly (busy_poll), then sleep in recv() with SO_RCVTIMEO = timeout."""
        spin = self.busy_poll if timeout is None else min(self.busy_poll, timeout)
        if spin > 0:
            clock = time.perf_counter
            end = clock() + spin
            recv, yield_core = sock.recv, os.sched_yield
            while clock() < end:
                yield_core()  # the sender may be waiting for this very core
                try:
                    return recv(DATAGRAM_SIZE + 1, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    pass
        if timeout != self._rcvtimeo:
            self._set_rcvtimeo(timeout)
        try:
            return sock.recv(DATAGRAM_SIZE + 1)
        except BlockingIOError:  # SO_RCVTIMEO expired
            return None

    def _set_rcvtimeo(self, timeout: Optional[float]) -> None:
        """Let the kernel time out recv() (one syscall per frame; 0 means no timeout)."""
        seconds, micros = 0, 0  # None: wait for ever
        if timeout is not None:
            seconds = int(timeout)
            micros = int((timeout - seconds) * 1e6)
            if seconds == 0 and micros == 0:
                micros = 1  # a tiny positive timeout must not mean "for ever"
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", seconds, micros))
        self._rcvtimeo = timeout

    def _unpack(self, datagram: bytes) -> Optional[Message]:
        if len(datagram) != DATAGRAM_SIZE or datagram[2] != VERSION or datagram[:2] != MAGIC:
            raise CanOperationError(
                f"hil_local: malformed datagram of {len(datagram)} bytes on channel {self.channel} "
                f"(expected {DATAGRAM_SIZE}-byte version {VERSION} frames: mixed hil versions?)"
            )
        _m, _v, _r, token, timestamp, can_id, length, flags, _r0, _r1 = HEAD.unpack_from(datagram)
        if token != self._heard_token:
            self._heard_token = token
            self._heard_suffix = f"-{token:08x}{SOCKET_SUFFIX}"
        is_fd = bool(flags & CANFD_FDF)
        if is_fd and not self.fd:
            return None  # a classic socket does not see FD frames (as SocketCAN without CAN_RAW_FD_FRAMES)
        is_extended = bool(can_id & CAN_EFF_FLAG)
        is_remote = bool(can_id & CAN_RTR_FLAG)
        return Message(
            timestamp=timestamp,
            arbitration_id=can_id & (CAN_EFF_MASK if is_extended else CAN_SFF_MASK),
            is_extended_id=is_extended,
            is_remote_frame=is_remote,
            is_error_frame=bool(can_id & CAN_ERR_FLAG),
            is_fd=is_fd,
            bitrate_switch=bool(flags & CANFD_BRS),
            error_state_indicator=bool(flags & CANFD_ESI),
            dlc=length,
            data=None if is_remote else datagram[DATA_OFFSET:DATA_OFFSET + length],
            channel=self.channel,
            is_rx=token != self._token,
            check=False,
        )

    def fileno(self) -> int:
        """The receive socket's descriptor, for select/asyncio.

        After a send() that had to wait, frames may sit in the in-memory backlog without
        the descriptor being readable: call recv(timeout=0) until it returns None.
        """
        if self._sock is None:
            raise CanOperationError(f"hil_local: bus on channel {self.channel} is shut down")
        return self._sock.fileno()

    @property
    def socket_path(self) -> str:
        """This node's socket file."""
        return self._path

    @property
    def channel_path(self) -> str:
        """The channel's directory."""
        return self._dir

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        """The channels of the default directory that have a node whose process lives."""
        base = default_base_dir()
        try:
            check_private_dir(base)
            channels = sorted(n for n in os.listdir(base) if CHANNEL_NAME.fullmatch(n))
        except (OSError, can.CanInitializationError):
            return []
        live = []
        for name in channels:
            try:
                if any(n.endswith(SOCKET_SUFFIX) and _pid_alive(n) for n in os.listdir(os.path.join(base, name))):
                    live.append({"interface": "hil_local", "channel": name})
            except OSError:
                pass
        return live
