"""A monotonic nanosecond clock callable from numba nopython code.

ISR timing is measured inside compiled code (the tick loops), where `time.perf_counter_ns`
is not available. `monotonic_ns()` calls libc's `clock_gettime(CLOCK_MONOTONIC)` (a vDSO
call, about 20 ns here) through an LLVM external declaration, which, unlike a ctypes
pointer, keeps the callers cacheable (`cache=True`): the symbol is resolved by name when
the cached code is loaded.
"""
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_CLOCK_MONOTONIC = 1


@intrinsic
def monotonic_ns(typingctx):
    """Nanoseconds of CLOCK_MONOTONIC, as int64 (nopython only)."""
    sig = types.int64()

    def codegen(context, builder, signature, args):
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

    return sig, codegen
