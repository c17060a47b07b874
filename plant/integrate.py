"""Fixed-step integration building blocks shared by the motor kernels.

The motor kernels (`plant.srm.step`, `plant.synrm.step`) integrate one tick as a chain of
*segments* whose boundaries are the PWM edges of the period (switching-resolved model) and
the load-step times; inside a segment the converter levels are constant and the state is
advanced by classic RK4 with `n_substeps(length, h_max)` equal sub-steps. A diode event
(a phase current reaching zero) is located inside a sub-step by a root find on the RK4
step itself, so the state at the event is the RK4 solution at that instant, and the rest
of the sub-step continues from there with the phase held at zero.

numba cannot cache a function that takes another jitted function as an argument, so the
derivative stays in each motor module; this module holds the pieces that do not need it:
the RK4 arithmetic on fixed-size tuples (the hot path allocates nothing: the state lives
in registers as an 8-tuple), the sub-step count, the Illinois root-find update,
`rotate`, which carries the cosine and sine of an angle through the RK4 stages and
sub-steps by small rotations, so that a motor kernel evaluates math.cos/math.sin once per
tick rather than in every derivative (the trigonometric calls were most of its cost), and
`decay_factors`, the exponentials of an exponential (Lawson) RK4 step: for a state q with
q' = -a q + b + R(t, q), a and b frozen at the step start, RK4 applied to the variation of
constants of the frozen part solves that part exactly (a plain R-L circuit, R = 0, has no
truncation error at all) and leaves RK4 only the small rest R (`plant.srm._exp_rk4`).
"""
import math

from plant.kernel import kernel

ROOT_TOL = 1e-10       # [relative to the sub-step] event-time tolerance of the root find
ROOT_MAX_ITER = 60
ROTATE_SERIES_MAX = 0.1  # [rad] up to this |delta| `rotate` uses its series (error < 3e-17)


@kernel
def n_substeps(length, h_max):
    """Equal sub-steps of at most h_max covering `length` [s] (at least one)."""
    if length <= h_max:
        return 1   # the common case (every average-model tick), without the division
    n = int(math.ceil(length / h_max - 1e-9))
    return n if n > 1 else 1


@kernel
def axpy8(z, h, k):
    """z + h k for 8-tuples."""
    return (z[0] + h * k[0], z[1] + h * k[1], z[2] + h * k[2], z[3] + h * k[3],
            z[4] + h * k[4], z[5] + h * k[5], z[6] + h * k[6], z[7] + h * k[7])


@kernel
def rk4_combine8(z, h, k1, k2, k3, k4):
    """The RK4 update z + h/6 (k1 + 2 k2 + 2 k3 + k4) for 8-tuples."""
    c = h / 6.0
    return (z[0] + c * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            z[1] + c * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            z[2] + c * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            z[3] + c * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            z[4] + c * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            z[5] + c * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            z[6] + c * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
            z[7] + c * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]))


@kernel
def illinois_update(h_lo, g_lo, h_hi, g_hi, h_new, g_new, side):
    """One Illinois (modified regula falsi) bracket update for a root of g on [h_lo, h_hi].

    g_lo > 0 >= g_hi on entry (a current still positive at h_lo, not at h_hi). Returns the
    new (h_lo, g_lo, h_hi, g_hi, side); halving the retained end's value when the same end
    is kept twice keeps the convergence superlinear.
    """
    if g_new > 0.0:
        h_lo, g_lo = h_new, g_new
        if side == 1:
            g_hi *= 0.5
        side = 1
    else:
        h_hi, g_hi = h_new, g_new
        if side == -1:
            g_lo *= 0.5
        side = -1
    return h_lo, g_lo, h_hi, g_hi, side


@kernel
def secant_point(h_lo, g_lo, h_hi, g_hi):
    """The regula-falsi point between the bracket ends (bisection if degenerate)."""
    den = g_lo - g_hi
    if den <= 0.0:
        return 0.5 * (h_lo + h_hi)
    h = h_lo + (h_hi - h_lo) * g_lo / den
    if not (h_lo < h < h_hi):
        return 0.5 * (h_lo + h_hi)
    return h


@kernel
def rotate(c, s, delta):
    """(cos(a + delta), sin(a + delta)) from (c, s) = (cos a, sin a).

    For |delta| < ROTATE_SERIES_MAX, cos delta and sin delta come from their Taylor series
    to the delta^8 and delta^9 terms (truncation below 3e-17, i.e. exact in float64), which
    costs a few multiplications instead of two libm calls; larger angles call libm.
    """
    if abs(delta) < ROTATE_SERIES_MAX:
        d2 = delta * delta
        # Horner forms of 1 - d^2/2! + ... + d^8/8! and d - d^3/3! + ... + d^9/9!
        cd = 1.0 - 0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)
                                                          * (1.0 - d2 * (1.0 / 56.0))))
        sd = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)
                                                * (1.0 - d2 * (1.0 / 42.0) * (1.0 - d2 * (1.0 / 72.0)))))
    else:
        cd = math.cos(delta)
        sd = math.sin(delta)
    return c * cd - s * sd, s * cd + c * sd


PHI_SERIES_MAX = 0.2  # [1] up to this |x| `decay_factors` sums phi1(x) from its series
# 1/(k+1)! for k = 0..11: phi1(x) = (e^x - 1)/x = sum x^k/(k+1)! (truncation < 1e-18 below 0.2)
_PHI1 = tuple(1.0 / math.factorial(k + 1) for k in range(12))


@kernel
def decay_factors(a, h):
    """(E(h/2), G(h/2), E(h), G(h)) of a decay rate a [1/s] over a step of h [s].

    E(t) = exp(-a t) and G(t) = (1 - exp(-a t))/a (= t at a = 0), so that E(t) q + G(t) b
    solves q' = -a q + b exactly. G(t) = t phi1(-a t) is summed from phi1's series near 0
    (no cancellation, no libm call); a = 0 gives (1, h/2, 1, h): the classic RK4 weights.
    """
    if a == 0.0:
        return 1.0, 0.5 * h, 1.0, h
    x = -0.5 * a * h
    if abs(x) < PHI_SERIES_MAX:
        c = _PHI1
        f = c[11]
        f = f * x + c[10]
        f = f * x + c[9]
        f = f * x + c[8]
        f = f * x + c[7]
        f = f * x + c[6]
        f = f * x + c[5]
        f = f * x + c[4]
        f = f * x + c[3]
        f = f * x + c[2]
        f = f * x + c[1]
        f = f * x + c[0]
    else:
        f = math.expm1(x) / x
    e = 1.0 + x * f                     # exp(-a h/2)
    g = 0.5 * h * f                     # G(h/2)
    return e, g, e * e, g * (e + 1.0)   # phi1(2x) = phi1(x) (e^x + 1)/2
