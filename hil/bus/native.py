"""The local bus's datagram I/O from numba nopython code: libc calls and the datagram layout.

A compiled node loop (hil.nodes.compiled_io) receives and sends the local bus's
datagrams (hil.bus.local: a 16-byte header, then SocketCAN's canfd_frame) itself, so a
lock-step tick costs no Python call at all. The libc functions (`recv`, `send`, `poll`,
`sched_yield`, `clock_gettime`, `__errno_location`) are called by symbol name from LLVM
intrinsics, as firmware.clock calls clock_gettime: the callers stay cacheable
(`cache=True`), the symbols being resolved when cached code is loaded.

    recv_nowait(fd, buf)           bytes received, or -errno (-EAGAIN: nothing queued)
    send_nowait(fd, buf, n)        bytes sent, or -errno (-EAGAIN: the peer's queue is full)
    poll_in(fd, timeout_ms)        > 0 when fd has a datagram to read, 0 on timeout, < 0 error
    yield_core()                   sched_yield()
    wall_time_s()                  CLOCK_REALTIME [s] (time.time(): the datagram timestamp)
    clock_ns()                     CLOCK_MONOTONIC [ns] (time.perf_counter_ns())
    sleep_until_ns(t_ns)           clock_nanosleep to t_ns on CLOCK_MONOTONIC (absolute)
    put_datagram(...)/frame_of()   write / read a datagram (hil.bus.local's layout)
    receive(fd, buf, spin_ns)      the next datagram, polling `spin_ns` as LocalBus.recv
    fan_out(...)                   a datagram to every peer that listens, never waiting
"""
from __future__ import annotations

import errno

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from hil.bus.local import (
    CANFD_BRS, CANFD_FDF, DATA_OFFSET, DATAGRAM_SIZE, HEADER_SIZE, MAGIC, VERSION,
)

EAGAIN = errno.EAGAIN
MSG_DONTWAIT = 0x40  # linux/socket.h
POLLIN = 0x001
CLOCK_REALTIME = 0
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MAGIC0, MAGIC1 = MAGIC[0], MAGIC[1]
# canfd_frame fields, from the datagram's start
CAN_ID_AT, LEN_AT, FLAGS_AT, TOKEN_AT, TIMESTAMP_AT = HEADER_SIZE, HEADER_SIZE + 4, HEADER_SIZE + 5, 4, 8
FD_BRS = CANFD_FDF | CANFD_BRS

_i8p = ir.IntType(8).as_pointer()
_i16 = ir.IntType(16)
_i32 = ir.IntType(32)
_i64 = ir.IntType(64)


def _libc(builder, name, ret, args):
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, args), name)


def _errno_or(builder, result):
    """result if >= 0, else -errno (as int64)."""
    loc = builder.call(_libc(builder, "__errno_location", _i32.as_pointer(), []), [])
    err = builder.sext(builder.load(loc), _i64)
    return builder.select(builder.icmp_signed("<", result, ir.Constant(_i64, 0)),
                          builder.neg(err), result)


def _data_pointer(context, builder, array_type, array):
    return builder.bitcast(context.make_array(array_type)(context, builder, array).data, _i8p)


@intrinsic
def recv_nowait(typingctx, fd, buf):
    """recv(fd, buf, len(buf), MSG_DONTWAIT): bytes received or -errno."""
    sig = types.int64(types.int64, buf)

    def codegen(context, builder, signature, args):
        fd_, buf_ = args
        size = builder.extract_value(context.make_array(signature.args[1])(context, builder, buf_).shape, 0)
        fn = _libc(builder, "recv", _i64, [_i32, _i8p, _i64, _i32])
        r = builder.call(fn, [builder.trunc(fd_, _i32), _data_pointer(context, builder, signature.args[1], buf_),
                              size, ir.Constant(_i32, MSG_DONTWAIT)])
        return _errno_or(builder, r)
    return sig, codegen


@intrinsic
def send_nowait(typingctx, fd, buf, n):
    """send(fd, buf, n, MSG_DONTWAIT): bytes sent or -errno."""
    sig = types.int64(types.int64, buf, types.int64)

    def codegen(context, builder, signature, args):
        fd_, buf_, n_ = args
        fn = _libc(builder, "send", _i64, [_i32, _i8p, _i64, _i32])
        r = builder.call(fn, [builder.trunc(fd_, _i32), _data_pointer(context, builder, signature.args[1], buf_),
                              n_, ir.Constant(_i32, MSG_DONTWAIT)])
        return _errno_or(builder, r)
    return sig, codegen


@intrinsic
def poll_in(typingctx, fd, timeout_ms):
    """poll() one descriptor for POLLIN: > 0 readable, 0 timed out, -errno on error."""
    sig = types.int64(types.int64, types.int64)

    def codegen(context, builder, signature, args):
        fd_, timeout_ = args
        pollfd = ir.LiteralStructType([_i32, _i16, _i16])  # struct pollfd {int fd; short events, revents;}
        p = cgutils.alloca_once(builder, pollfd)
        zero = ir.Constant(_i32, 0)
        builder.store(builder.trunc(fd_, _i32), builder.gep(p, [zero, zero]))
        builder.store(ir.Constant(_i16, POLLIN), builder.gep(p, [zero, ir.Constant(_i32, 1)]))
        builder.store(ir.Constant(_i16, 0), builder.gep(p, [zero, ir.Constant(_i32, 2)]))
        fn = _libc(builder, "poll", _i32, [pollfd.as_pointer(), _i64, _i32])
        r = builder.call(fn, [p, ir.Constant(_i64, 1), builder.trunc(timeout_, _i32)])
        return _errno_or(builder, builder.sext(r, _i64))
    return sig, codegen


@intrinsic
def yield_core(typingctx):
    """sched_yield(): the peer we wait for may be waiting for this very core."""
    def codegen(context, builder, signature, args):
        builder.call(_libc(builder, "sched_yield", _i32, []), [])
        return context.get_dummy_value()
    return types.none(), codegen


@intrinsic
def wall_time_s(typingctx):
    """CLOCK_REALTIME in seconds (time.time())."""
    def codegen(context, builder, signature, args):
        timespec = ir.ArrayType(_i64, 2)
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(_libc(builder, "clock_gettime", _i32, [_i32, timespec.as_pointer()]),
                     [ir.Constant(_i32, CLOCK_REALTIME), ts])
        zero = ir.Constant(_i32, 0)
        sec = builder.sitofp(builder.load(builder.gep(ts, [zero, zero])), ir.DoubleType())
        nsec = builder.sitofp(builder.load(builder.gep(ts, [zero, ir.Constant(_i32, 1)])), ir.DoubleType())
        return builder.fadd(sec, builder.fmul(nsec, ir.Constant(ir.DoubleType(), 1e-9)))
    return types.float64(), codegen


@intrinsic
def clock_ns(typingctx):
    """CLOCK_MONOTONIC [ns] from the kernel (time.perf_counter_ns's clock). The node loops
    pace and time out on it: firmware.clock's TSC scale may drift from it by parts per
    million, tens of microseconds over a real-time run."""
    def codegen(context, builder, signature, args):
        timespec = ir.ArrayType(_i64, 2)
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(_libc(builder, "clock_gettime", _i32, [_i32, timespec.as_pointer()]),
                     [ir.Constant(_i32, CLOCK_MONOTONIC), ts])
        zero = ir.Constant(_i32, 0)
        sec = builder.load(builder.gep(ts, [zero, zero]))
        nsec = builder.load(builder.gep(ts, [zero, ir.Constant(_i32, 1)]))
        return builder.add(builder.mul(sec, ir.Constant(_i64, 1_000_000_000)), nsec)
    return types.int64(), codegen


@intrinsic
def sleep_until_ns(typingctx, t_ns):
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to `t_ns` (clock_ns's scale);
    0, or the error number (EINTR: a signal came)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        (t,) = args
        timespec = ir.ArrayType(_i64, 2)
        ts = cgutils.alloca_once(builder, timespec)
        zero = ir.Constant(_i32, 0)
        billion = ir.Constant(_i64, 1_000_000_000)
        builder.store(builder.sdiv(t, billion), builder.gep(ts, [zero, zero]))
        builder.store(builder.srem(t, billion), builder.gep(ts, [zero, ir.Constant(_i32, 1)]))
        fn = _libc(builder, "clock_nanosleep", _i32, [_i32, _i32, timespec.as_pointer(), timespec.as_pointer()])
        r = builder.call(fn, [ir.Constant(_i32, CLOCK_MONOTONIC), ir.Constant(_i32, TIMER_ABSTIME),
                              ts, ir.Constant(timespec.as_pointer(), None)])
        return builder.sext(r, _i64)
    return sig, codegen


@intrinsic
def _store_f64(typingctx, buf, at, value):
    """buf[at:at+8] = the bytes of float64 `value` (little-endian, as struct "<d")."""
    sig = types.none(buf, types.int64, types.float64)

    def codegen(context, builder, signature, args):
        buf_, at_, value_ = args
        p = builder.gep(_data_pointer(context, builder, signature.args[0], buf_), [at_])
        builder.store(value_, builder.bitcast(p, ir.DoubleType().as_pointer()))
        return context.get_dummy_value()
    return sig, codegen


@njit(cache=True, nogil=True)
def put_datagram(out, token, can_id, flags, payload, length):
    """A local-bus datagram of a standard-ID data frame into out[:DATAGRAM_SIZE]: the
    same bytes as LocalBus.send_frame packs (timestamp: now)."""
    out[0] = MAGIC0
    out[1] = MAGIC1
    out[2] = VERSION
    out[3] = 0
    for b in range(4):
        out[TOKEN_AT + b] = (token >> (8 * b)) & 0xFF
        out[CAN_ID_AT + b] = (can_id >> (8 * b)) & 0xFF
    _store_f64(out, TIMESTAMP_AT, wall_time_s())
    out[LEN_AT] = length
    out[FLAGS_AT] = flags
    out[LEN_AT + 2] = 0
    out[LEN_AT + 3] = 0
    for b in range(DATAGRAM_SIZE - DATA_OFFSET):
        out[DATA_OFFSET + b] = payload[b] if b < length else 0


@njit(cache=True, nogil=True)
def frame_of(datagram, n):
    """(can_id with SocketCAN's flags, data length, canfd flags) of a received datagram,
    or can_id -1 for one that is not a version-VERSION local-bus datagram."""
    if n != DATAGRAM_SIZE or datagram[0] != MAGIC0 or datagram[1] != MAGIC1 or datagram[2] != VERSION:
        return np.int64(-1), np.int64(0), np.int64(0)
    can_id = np.int64(0)
    for b in range(4):
        can_id |= np.int64(datagram[CAN_ID_AT + b]) << (8 * b)
    return can_id, np.int64(datagram[LEN_AT]), np.int64(datagram[FLAGS_AT])


@njit(cache=True, nogil=True)
def receive(rx_fd, buf, spin_ns):
    """The next datagram into buf: its length; 0 if none came within `spin_ns` (polling
    and yielding the core meanwhile, as LocalBus.recv's busy_poll); -errno on error."""
    n = recv_nowait(rx_fd, buf)
    if n != -EAGAIN:
        return n
    end = clock_ns() + spin_ns
    while clock_ns() < end:
        yield_core()
        n = recv_nowait(rx_fd, buf)
        if n != -EAGAIN:
            return n
    return np.int64(0)


@njit(cache=True, nogil=True)
def fan_out(datagram, kind, peer_fds, accepts, generation, seen):
    """LocalBus._fan_out of `datagram` to the peers that accept frame kind `kind`
    (a column of `accepts`), never waiting: -1 when every peer has it, else the index of
    the first peer not served (its queue full, an error, or 0 when the channel's
    membership changed) for LocalBus.send_rest to finish."""
    if generation[0] != seen:
        return np.int64(0)
    for p in range(peer_fds.shape[0]):
        if accepts[p, kind]:
            if send_nowait(peer_fds[p], datagram, DATAGRAM_SIZE) != DATAGRAM_SIZE:
                return np.int64(p)
    return np.int64(-1)
