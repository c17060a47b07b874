"""Sensor models: phase-current and DC-bus ADC, incremental encoder, seeded noise.

`sample(m, sp, rng, codes)` turns the physical quantities of a motor kernel's `measure`
(m = [i_a, i_b, i_c, v_dc, theta_M]) into what the firmware's registers hold, at the
PWM-synchronous sampling instant (the tick start):

    adc_ix  = round(i_x gain / (2 range_i) 2^bits + 2^(bits-1) + offset + noise N(0,1))
    adc_vdc = round(v_dc gain / range_v 2^bits + offset + noise N(0,1))

clamped to [0, 2^bits - 1], round half up. The firmware's inverse is firmware/board.py:
i = (code - 2^(bits-1)) 2 range_i / 2^bits, v = code range_v / 2^bits.

Encoder: quadrature x4, 4 lines counts per revolution, count = floor(direction theta_M
4 lines / 2 pi) modulo 2^16 (uint16 wrapping, as a timer in encoder mode). The index mark
is at theta_M = 0 (mod 2 pi) in the counting sense; status bit 0 is set when the index
passed since the previous sample (the peripheral's index-event flag, cleared on read).

`rng` is the sensors' uint64 state: rng[0] the splitmix64 generator state, rng[1] the
previous revolution number (two's complement), rng[2] 1 once a first sample was taken.
Noise: splitmix64 uniforms and Box-Muller, deterministic from the scenario seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from plant.validate import integer, number, reject_unknown

CODE_NAMES = ("adc_ia", "adc_ib", "adc_ic", "adc_vdc", "encoder_count", "status")
STATUS_INDEX = 1   # status bit 0: encoder index seen since the previous sample

# packed sensor parameters
S_BITS = 0
S_I_RANGE = 1      # [A]
S_V_RANGE = 2      # [V]
S_OFFSET = 3       # [codes]
S_GAIN = 4
S_NOISE = 5        # [codes rms]
S_LINES = 6
S_DIRECTION = 7
S_INDEX = 8
# derived once by `pack`, with the very operations `sample` used to do per call, so the
# codes are unchanged: 2^bits (a pow() per call before), the current scale and zero code,
# counts per revolution and its log2 (a power of two: the revolution is a shift)
S_FULL = 9          # 2^bits
S_AMPS_TO_CODES = 10  # [codes/A] gain 2^bits / (2 range_i)
S_ZERO = 11         # [codes] 2^(bits-1) + offset
S_CPR = 12          # [counts/rev] 4 lines
S_CPR_SHIFT = 13    # log2(4 lines)
SENSOR_SIZE = 14

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@dataclass(frozen=True)
class SensorParams:
    """[sensors]: ADC and encoder of the board."""

    adc_bits: int = 12
    adc_current_range: float = 20.0   # [A] full scale is +-range
    adc_vdc_range: float = 500.0      # [V] full scale 0..range
    adc_offset: float = 0.0           # [codes] offset error
    adc_gain: float = 1.0             # gain error factor
    adc_noise: float = 0.0            # [codes rms] gaussian noise
    encoder_lines: int = 1024         # power of two
    encoder_direction: int = 1        # +1 | -1
    encoder_index: bool = True

    def __post_init__(self):
        integer("sensors", "adc_bits", self.adc_bits, lo=8, hi=16)
        number("sensors", "adc_current_range", self.adc_current_range, lo=0.0, lo_open=True)
        number("sensors", "adc_vdc_range", self.adc_vdc_range, lo=0.0, lo_open=True)
        number("sensors", "adc_offset", self.adc_offset)
        number("sensors", "adc_gain", self.adc_gain, lo=0.0, lo_open=True)
        number("sensors", "adc_noise", self.adc_noise, lo=0.0)
        integer("sensors", "encoder_lines", self.encoder_lines, lo=1, hi=1 << 14)
        if self.encoder_lines & (self.encoder_lines - 1):
            raise ValueError(f"sensors.encoder_lines: must be a power of two, got {self.encoder_lines}")
        if self.encoder_direction not in (1, -1) or isinstance(self.encoder_direction, bool):
            raise ValueError(f"sensors.encoder_direction: must be +1 or -1, got {self.encoder_direction!r}")
        if not isinstance(self.encoder_index, bool):
            raise ValueError(f"sensors.encoder_index: must be true or false, got {self.encoder_index!r}")

    @classmethod
    def from_dict(cls, section: dict) -> "SensorParams":
        reject_unknown("sensors", section, cls)
        if "kind" in section:
            raise ValueError("sensors.kind: unknown key")
        return cls(**section)

    def pack(self) -> np.ndarray:
        sp = np.zeros(SENSOR_SIZE)
        sp[S_BITS] = self.adc_bits
        sp[S_I_RANGE] = self.adc_current_range
        sp[S_V_RANGE] = self.adc_vdc_range
        sp[S_OFFSET] = self.adc_offset
        sp[S_GAIN] = self.adc_gain
        sp[S_NOISE] = self.adc_noise
        sp[S_LINES] = self.encoder_lines
        sp[S_DIRECTION] = self.encoder_direction
        sp[S_INDEX] = 1.0 if self.encoder_index else 0.0
        full = 2.0 ** self.adc_bits
        sp[S_FULL] = full
        sp[S_AMPS_TO_CODES] = self.adc_gain * full / (2.0 * self.adc_current_range)
        sp[S_ZERO] = 0.5 * full + self.adc_offset
        cpr = 4 * self.encoder_lines
        sp[S_CPR] = cpr
        sp[S_CPR_SHIFT] = cpr.bit_length() - 1
        return sp


def new_rng(seed: int) -> np.ndarray:
    """The sensors' uint64 state for a scenario seed (any int, reduced modulo 2^64)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"scenario.seed: must be an integer, got {seed!r}")
    rng = np.zeros(3, dtype=np.uint64)
    rng[0] = np.uint64(int(seed) % (1 << 64))
    return rng


@njit(cache=True)
def next_uint64(rng):
    """splitmix64: advance rng[0] and return the next 64-bit output."""
    s = rng[0] + _GOLDEN
    rng[0] = s
    z = (s ^ (s >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def uniform(rng):
    """A uniform double in (0, 1] (53 random bits)."""
    return (float(next_uint64(rng) >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def gaussian_pair(rng):
    """Two independent standard normal values (Box-Muller)."""
    r = math.sqrt(-2.0 * math.log(uniform(rng)))
    phi = 2.0 * math.pi * uniform(rng)
    return r * math.cos(phi), r * math.sin(phi)


@njit(cache=True)
def _code(value, top):
    c = math.floor(value + 0.5)
    if c < 0.0:
        return 0
    if c > top:
        return int(top)
    return int(c)


# inlined into the compiled loops that call it once a tick (a call passes its four arrays
# as 28 words through the stack)
@njit(cache=True, inline="always")
def sample(m, sp, rng, codes):
    """Codes [adc_ia, adc_ib, adc_ic, adc_vdc, encoder_count, status] from m (int32[6])."""
    full = sp[S_FULL]
    top = full - 1.0
    gain = sp[S_GAIN]
    offset = sp[S_OFFSET]
    noise = sp[S_NOISE]
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    n3 = 0.0
    if noise > 0.0:
        n0, n1 = gaussian_pair(rng)
        n2, n3 = gaussian_pair(rng)
    amps_to_codes = sp[S_AMPS_TO_CODES]   # [codes/A]
    zero = sp[S_ZERO]
    codes[0] = _code(m[0] * amps_to_codes + zero + noise * n0, top)
    codes[1] = _code(m[1] * amps_to_codes + zero + noise * n1, top)
    codes[2] = _code(m[2] * amps_to_codes + zero + noise * n2, top)
    codes[3] = _code(m[3] * gain * full / sp[S_V_RANGE] + offset + noise * n3, top)
    cpr = int(sp[S_CPR])
    absolute = int(math.floor(sp[S_DIRECTION] * m[4] * cpr / (2.0 * math.pi)))
    codes[4] = absolute & 0xFFFF
    # floor(absolute / cpr) as a shift (cpr a power of two): index marks at multiples of cpr
    revolution = absolute >> int(sp[S_CPR_SHIFT])
    status = 0
    if rng[2] != 0 and sp[S_INDEX] != 0.0:
        if revolution != np.int64(rng[1]):
            status |= STATUS_INDEX
    rng[1] = np.uint64(revolution)
    rng[2] = np.uint64(1)
    codes[5] = status
    return
