"""A deliberately slow SRM firmware for the real-time overrun tests (tests/test_timing_realtime.py),
and the shipped one at any tick for the pacing tests (tests/test_bus_speed.py).

The shipped `srm-pi2d` firmware with its current ISR wrapped: on every SLOW_EVERY-th tick
(from tick SLOW_FIRST on) the wrapper busy-waits SLOW_NS on the monotonic clock after the
real ISR, as an ISR with a rare slow path would. COLD_START: the same wrapped once at its
first call (tick 0, a cold call made slow on purpose) and once at LATE_SLOW_TICK. A scenario names it as
firmware.name = "slow_firmware:FIRMWARE"; the node processes import it from tests/
(the test puts that directory on their PYTHONPATH). Its ISR specs are built directly, not
with @isr, so they never enter the registry of shipped ISRs.
"""
import dataclasses

from numba import njit

from firmware import srm

from firmware.clock import monotonic_ns
from firmware.isr import IsrSpec
from firmware.program import Firmware
from firmware.scheduler import due, record_call
from firmware.srm.current import current_isr
from firmware.srm.memory import DEFAULTS, PARAMS_DTYPE, STATE_DTYPE, make_params, make_state
from firmware.srm.speed import speed_isr

SLOW_EVERY = 50    # [ticks] one slow call in 50
SLOW_FIRST = 25    # [tick] of the first slow call
SLOW_NS = 2_500_000  # [ns] busy wait of a slow call: 2.5 ticks of the 1 ms test tick, so it misses
SPEED_DIVISOR = 10
LATE_SLOW_TICK = 30      # [tick] the cold-start firmware's later slow call
COLD_SLOW_NS = 1_000_000  # [ns] busy wait of the cold-start firmware's slow calls: 50 budgets


@njit(cache=True, nogil=True, error_model="numpy")
def slow_current_isr(inputs, state, params, outputs):
    """srm.current, plus a busy wait of SLOW_NS on ticks SLOW_FIRST + n SLOW_EVERY."""
    current_isr(inputs, state, params, outputs)
    k = inputs[0].tick
    if k >= SLOW_FIRST and (k - SLOW_FIRST) % SLOW_EVERY == 0:
        t0 = monotonic_ns()
        while monotonic_ns() - t0 < SLOW_NS:
            pass


@njit(cache=True, nogil=True, error_model="numpy")
def cold_start_current_isr(inputs, state, params, outputs):
    """srm.current, plus a busy wait of COLD_SLOW_NS at tick 0 (its first call: a cold
    call made slow on purpose) and at LATE_SLOW_TICK (a slow call of a warm ISR)."""
    current_isr(inputs, state, params, outputs)
    k = inputs[0].tick
    if k == 0 or k == LATE_SLOW_TICK:
        t0 = monotonic_ns()
        while monotonic_ns() - t0 < COLD_SLOW_NS:
            pass


def slow_ticks(ticks: int) -> int:
    """How many slow calls a run of `ticks` ticks makes."""
    return 0 if ticks <= SLOW_FIRST else (ticks - 1 - SLOW_FIRST) // SLOW_EVERY + 1


@njit(cache=True, nogil=True)
def tick(inputs, state, params, outputs, counters, timing, probe):
    k = inputs[0].tick
    t0 = monotonic_ns()
    slow_current_isr(inputs, state, params, outputs)
    record_call(timing, 0, monotonic_ns() - t0, k)
    if due(counters, 1, SPEED_DIVISOR):
        t0 = monotonic_ns()
        speed_isr(inputs, state, params, outputs)
        record_call(timing, 1, monotonic_ns() - t0, k)
    probe[0] = state[0].w_ref
    probe[1] = state[0].w_est


@njit(cache=True, nogil=True)
def cold_start_tick(inputs, state, params, outputs, counters, timing, probe):
    k = inputs[0].tick
    t0 = monotonic_ns()
    cold_start_current_isr(inputs, state, params, outputs)
    record_call(timing, 0, monotonic_ns() - t0, k)
    if due(counters, 1, SPEED_DIVISOR):
        t0 = monotonic_ns()
        speed_isr(inputs, state, params, outputs)
        record_call(timing, 1, monotonic_ns() - t0, k)
    probe[0] = state[0].w_ref
    probe[1] = state[0].w_est


SLOW_CURRENT = IsrSpec("test.slow_current", 100e-6, 20e-6, "float32", slow_current_isr,
                       "srm.current with a rare busy wait")
SPEED = speed_isr.isr_spec

FIRMWARE = Firmware(
    name="slow-srm",
    isrs=(SLOW_CURRENT, SPEED),
    divisors=(1, SPEED_DIVISOR),
    state_dtype=STATE_DTYPE,
    params_dtype=PARAMS_DTYPE,
    make_params=make_params,
    make_state=make_state,
    tick=tick,
    defaults=dict(DEFAULTS),
    probe_names=("w_ref", "w_M_est"),
    description="srm-pi2d with a deliberately slow current ISR (tests)",
    motor_kind="srm",
)

# the shipped srm-pi2d without its tick range, for tests of the bus loops' real-time pacing
# at a tick (1 ms, which Python thread pairs hold) the drive is not built to control well
ANY_TICK = dataclasses.replace(srm.FIRMWARE, name="srm-pi2d-any-tick", tick_range=None)

# a first call slow on purpose (at tick 0) and one later slow call (at LATE_SLOW_TICK), for
# the tests of cold calls (tests/test_timing.py): the first is cold, the later an overrun
COLD_START = dataclasses.replace(
    FIRMWARE, name="cold-start-srm", tick=cold_start_tick,
    isrs=(IsrSpec("test.cold_start_current", 100e-6, 20e-6, "float32", cold_start_current_isr,
                  "srm.current, slow at tick 0 and at LATE_SLOW_TICK"), SPEED),
    description="srm-pi2d whose current ISR is slow at its first call and once later (tests)")
