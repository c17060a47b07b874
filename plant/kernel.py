"""The plant's numba decorator: every motor, converter, mechanics and integrator kernel is
compiled with it (cached, with floating-point contraction).

Contraction lets LLVM fuse a*b + c into one FMA instruction: fewer instructions on the
RK4 stages' dependency chains and one rounding instead of two (the average SRM tick
13 % and the switching one 12 % faster, tools/bench_plant.py; every solve_ivp bound of
tests/test_plant_*.py holds with the same margins). Nothing is reordered, so a run is
still deterministic on one machine, and the bus and in-process runs stay bit-identical;
a CPU without FMA gives results that differ in the last bits (as different libm builds
already do for sin and cos). The sensors are not compiled with it: an ADC code is a
rounding of m k + zero, and its boundaries should not move with the CPU.

`error_model="numpy"`, as the firmware's ISRs have it: a division by zero gives inf or
nan instead of a ZeroDivisionError, so no division carries a zero test and an exception
path (every divisor here is a validated positive constant, an inductance, or guarded;
the SRM plant step 4 % fewer instructions). The results of every other division are
the same bits.
"""
from numba import njit

FASTMATH = {"contract"}  # numba takes a set (not a frozenset); never mutated


def kernel(fn=None, **options):
    """`njit(cache=True, error_model="numpy", fastmath={"contract"}, **options)`, bare or
    with options.

    Except with inline="always": numba inlines such a kernel into its callers' IR, where it
    takes the caller's flags, so it gets no fastmath of its own, and computes the same
    called on its own (the Python loop calls `step`) or inlined (the compiled loops inline
    it, and they have no fastmath): the bus, batch and Python runs stay bit-identical.
    Inlined into a kernel (`_rates` into the integrators), it is contracted with it. The
    error model it keeps: it changes no bits, and the generated loops have it too."""
    options = {"cache": True, "error_model": "numpy", **options}
    if options.get("inline") != "always":
        options.setdefault("fastmath", set(FASTMATH))
    if fn is None:
        return njit(**options)
    return njit(**options)(fn)
