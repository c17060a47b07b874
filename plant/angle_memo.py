"""The motor kernels' angle memo: the cosine and sine of the electrical angle, kept in p.

A motor's equations need the rotor's electrical angle only through its cosine and sine.
Inside a tick the kernels carry that pair through every RK4 stage and sub-step by small
exact rotations (`plant.integrate.rotate`); the memo carries it on across ticks, so that
libm's sin and cos run once per run (and after anything moved the angle), not once per
tick: a tick's libm sincos was 4-5 % of the batch loop's time.

    p[P_MEMO_THETA]   the mechanical angle theta_M [rad] the pair belongs to (NaN: none)
    p[P_MEMO_COS]     cos(scale theta_M)
    p[P_MEMO_SIN]     sin(scale theta_M)

`angle_cs(theta, scale, p)` returns the memo's pair when theta is the memo's angle, else
libm's (and keeps it); a kernel's step ends with `keep_angle(p, theta, c, s)` for the
angle it reached and the pair it rotated there. So the pair a tick starts from is the
previous tick's rotated one, equal to libm's to the last bits (rotate's series is exact
in float64, the rounding of a rotation is an ulp): one more rotation in the chain the
sub-steps of a tick already make. Anything that sets the angle (a test, a reset) gives a
different theta and so a fresh libm pair. theta = 0 is never taken from the memo: +0 and
-0 compare equal, their sines differ in sign.
"""
import math

from plant import layout as L
from plant.kernel import kernel


@kernel
def keep_angle(p, theta, c, s):
    """Remember (c, s) as the cosine and sine of the electrical angle at theta_M = theta."""
    p[L.P_MEMO_THETA] = theta
    p[L.P_MEMO_COS] = c
    p[L.P_MEMO_SIN] = s


@kernel
def angle_cs(theta, scale, p):
    """(cos, sin) of the electrical angle scale theta: the memo's if it holds theta, else
    libm's, remembered."""
    if theta == p[L.P_MEMO_THETA] and theta != 0.0:
        return p[L.P_MEMO_COS], p[L.P_MEMO_SIN]
    th = scale * theta
    c = math.cos(th)
    s = math.sin(th)
    keep_angle(p, theta, c, s)
    return c, s
