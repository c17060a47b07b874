"""Integer cube roots for the fixed-point SynRM firmware (a primitive firmware/fixed.py lacks).

Part of `firmware.synrm`, used by the fixed-point speed and position ISRs
(`fixed_speed.py`) for the e^(1/3) of the paper's controllers (33) and (46). Integer
arithmetic only, numba-compiled, no allocation, cannot overflow (so no counter).

`icbrt(n)`: round-to-nearest cube root of an int64 n >= 0 (digit-by-digit, 3 bits per
step, 21 steps). `cbrt_q(x, shift)`: odd cube root of x * 2**shift, i.e. a Q(f_in) value's
root in Q(f_out) with shift = 3 f_out - f_in. |x * 2**shift| must stay below 2**62.
"""
import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def icbrt(n):
    """round(n ** (1/3)) for an int64 0 <= n < 2**63 (0 for n <= 0)."""
    x = np.int64(n)
    if x <= 0:
        return np.int64(0)
    y = np.int64(0)
    for step in range(21):
        s = np.int64(60 - 3 * step)
        y = y << np.int64(1)
        b = np.int64(3) * y * (y + np.int64(1)) + np.int64(1)
        if (x >> s) >= b:       # x >= b * 2**s without forming b * 2**s first
            x -= b << s
            y += np.int64(1)
    # x = n - y**3 now; round up when n >= (y + 1/2)**3, i.e. 8 x >= 12 y^2 + 6 y + 1
    if np.int64(8) * x >= np.int64(12) * y * y + np.int64(6) * y + np.int64(1):
        y += np.int64(1)
    return y


@njit(**_JIT)
def cbrt_q(x, shift):
    """Odd cube root of x * 2**shift (x any int64, shift >= 0), rounded to nearest."""
    v = np.int64(x)
    if v < 0:
        return -icbrt((-v) << np.int64(shift))
    return icbrt(v << np.int64(shift))
