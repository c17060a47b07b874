"""A monotonic nanosecond clock callable from numba nopython code.

ISR timing is measured inside compiled code (the tick loops), where `time.perf_counter_ns`
is not available. `monotonic_ns()` is an LLVM intrinsic with two sources, chosen once per
process by `calibrate()`, before the first figure is timed (`clock_source()` says which):

- "tsc": the CPU's time-stamp counter (`llvm.readcyclecounter`, i.e. rdtsc, not
  serialising: a read may move by a few instructions) scaled to nanoseconds with a factor
  calibrated against CLOCK_MONOTONIC (about 5 ms, the best-bracketed of several
  pairs). 12.5 ns a read here (min 8 ns), against 20 ns for clock_gettime; `hil bench`
  prints it. Used on x86-64 Linux when the CPU
  declares an invariant TSC (`constant_tsc` and `nonstop_tsc`: the same rate on every
  core and in every power state, which is also what makes Linux use it as its clock).
- "clock_gettime": libc's `clock_gettime(CLOCK_MONOTONIC)` (a vDSO call, about 20 ns),
  everywhere else, or when `HIL_CLOCK=clock_gettime` asks for it.

Both keep the callers cacheable (`cache=True`): the compiled code refers to
`clock_gettime` and to the calibration record `hil_clock_calibration` by symbol name, and
both are resolved when the cached code is loaded (this module registers the record's
address with LLVM at import, before any code that uses the clock can be loaded). The
readings are nanoseconds on CLOCK_MONOTONIC's scale at calibration; over a run the TSC
scale may drift from the kernel's (NTP slewing) by parts per million, which does not
matter for durations of nanoseconds to seconds.
"""
import ctypes
import os
import platform
import threading
import time
import warnings

from llvmlite import binding as llvm
from llvmlite import ir
from numba import config as numba_config
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from firmware.clock_choice import SOURCES, setting_error  # noqa: F401  (re-exported)

_CLOCK_MONOTONIC = 1
_SYMBOL = "hil_clock_calibration"
CALIBRATION_S = 0.005  # [s] TSC calibration interval

# the calibration record: [source (0 clock_gettime, 1 tsc), tsc0, ns0, bits of ns per tick]
_CALIBRATION = (ctypes.c_int64 * 4)()
llvm.add_symbol(_SYMBOL, ctypes.addressof(_CALIBRATION))

_X86 = platform.machine().lower() in ("x86_64", "amd64")


def _clock_gettime_ns(builder):
    i32 = ir.IntType(32)
    i64 = ir.IntType(64)
    timespec = ir.ArrayType(i64, 2)  # struct timespec {time_t tv_sec; long tv_nsec;}
    fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
    fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
    ts = cgutils.alloca_once(builder, timespec)
    builder.call(fn, [ir.Constant(i32, _CLOCK_MONOTONIC), ts])
    zero = ir.Constant(i32, 0)
    sec = builder.load(builder.gep(ts, [zero, zero]))
    nsec = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
    return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)


def _cycle_counter(builder):
    fnty = ir.FunctionType(ir.IntType(64), [])
    fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
    return builder.call(fn, [])


def _calibration_record(builder):
    i64 = ir.IntType(64)
    record = builder.module.globals.get(_SYMBOL)
    if record is None:
        record = ir.GlobalVariable(builder.module, ir.ArrayType(i64, 4), _SYMBOL)
        record.linkage = "external"
    return record


@intrinsic
def monotonic_ns(typingctx):
    """Nanoseconds of CLOCK_MONOTONIC (or the TSC calibrated to it), as int64 (nopython only)."""
    sig = types.int64()

    def codegen(context, builder, signature, args):
        if not _X86:
            return _clock_gettime_ns(builder)
        i32 = ir.IntType(32)
        i64 = ir.IntType(64)
        record = _calibration_record(builder)

        def field(n):
            return builder.gep(record, [ir.Constant(i32, 0), ir.Constant(i32, n)])

        use_tsc = builder.icmp_signed("==", builder.load(field(0)), ir.Constant(i64, 1))
        with builder.if_else(use_tsc, likely=True) as (tsc_branch, libc_branch):
            with tsc_branch:
                cycles = builder.sub(_cycle_counter(builder), builder.load(field(1)))
                scale = builder.load(builder.bitcast(field(3), ir.DoubleType().as_pointer()))
                elapsed = builder.fmul(builder.sitofp(cycles, ir.DoubleType()), scale)
                ns_tsc = builder.add(builder.load(field(2)), builder.fptosi(elapsed, i64))
                block_tsc = builder.block
            with libc_branch:
                ns_libc = _clock_gettime_ns(builder)
                block_libc = builder.block
        ns = builder.phi(i64)
        ns.add_incoming(ns_tsc, block_tsc)
        ns.add_incoming(ns_libc, block_libc)
        return ns

    return sig, codegen


@intrinsic
def _cycles(typingctx):
    """The raw time-stamp counter (x86-64 only)."""
    def codegen(context, builder, signature, args):
        return _cycle_counter(builder)

    return types.int64(), codegen


@njit(cache=True)
def _bracketed_pair(tries):
    """(tsc, CLOCK_MONOTONIC ns) read together: the pair of `tries` with the tightest
    bracket of two TSC reads around the clock read (the least disturbed one)."""
    best_gap = -1
    best_tsc = 0
    best_ns = 0
    for _ in range(tries):
        a = _cycles()
        ns = monotonic_ns()
        b = _cycles()
        if best_gap < 0 or b - a < best_gap:
            best_gap = b - a
            best_tsc = a + (b - a) // 2
            best_ns = ns
    return best_tsc, best_ns


def _invariant_tsc() -> bool:
    """True on x86-64 Linux with an invariant TSC (see the module docstring)."""
    if not _X86:
        return False
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return {"constant_tsc", "nonstop_tsc"} <= flags
    except OSError:
        pass
    return False


def calibrate() -> None:
    """Choose the source and, for the TSC, measure its rate against CLOCK_MONOTONIC: once
    per process, before the first figure is timed (firmware.scheduler.new_timing, the
    measurements of hil.timing, `clock_source`). Not at import: it is the process's first
    compiled call, which starts numba's compiler (half a second), and a process that
    only loads a scenario (the host of a bus run, before it starts its nodes) times
    nothing. Until then `monotonic_ns` reads clock_gettime."""
    global _calibrated
    if _calibrated:
        return
    with _calibrating:
        if not _calibrated:
            _measure()
            _calibrated = True


_calibrated = False
_calibrating = threading.Lock()  # the nodes of a run on the virtual bus are threads


def _measure() -> None:
    _CALIBRATION[0] = 0
    error = setting_error()
    if error:
        warnings.warn(error, RuntimeWarning, stacklevel=2)
    wanted = "" if error else os.environ.get("HIL_CLOCK", "")
    if wanted == "clock_gettime" or not _invariant_tsc() or numba_config.DISABLE_JIT:
        return   # (without numba's JIT the intrinsics cannot run: the `hil` command refuses it)
    tsc0, ns0 = _bracketed_pair(50)   # CALIBRATION[0] = 0 here: monotonic_ns is libc's
    time.sleep(CALIBRATION_S)
    tsc1, ns1 = _bracketed_pair(50)
    if tsc1 <= tsc0 or ns1 <= ns0:
        return  # a counter that does not advance: keep clock_gettime
    scale = ctypes.c_double((ns1 - ns0) / (tsc1 - tsc0))   # [ns per TSC tick]
    _CALIBRATION[1] = tsc1
    _CALIBRATION[2] = ns1
    _CALIBRATION[3] = ctypes.cast(ctypes.pointer(scale), ctypes.POINTER(ctypes.c_int64))[0]
    _CALIBRATION[0] = 1


def clock_source() -> str:
    """"tsc" or "clock_gettime": what `monotonic_ns` reads in this process."""
    calibrate()
    return SOURCES[_CALIBRATION[0]]


def tsc_ns_per_tick() -> float:
    """[ns] the calibrated TSC period (0.0 when the source is clock_gettime)."""
    calibrate()
    if _CALIBRATION[0] != 1:
        return 0.0
    return ctypes.cast(ctypes.pointer(ctypes.c_int64(_CALIBRATION[3])),
                       ctypes.POINTER(ctypes.c_double))[0]

