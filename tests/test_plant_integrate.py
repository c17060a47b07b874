"""The integrator's building blocks (plant/integrate.py) and the kernels' hot-path inputs.

`rotate` replaces the libm cosine and sine of every RK4 stage in both motor kernels, so it
must be exact to float64 rounding: the series branch (|delta| < ROTATE_SERIES_MAX) and the
libm branch both, on either side of the threshold. `decay_factors` (the exponential RK4
step of the SRM) likewise, on both of its branches. The constant tuples the kernels take
instead of the packed array must hold the packed values.
"""
import math

import numpy as np
import pytest

from plant import Plant, layout, srm, synrm
from plant.integrate import PHI_SERIES_MAX, ROTATE_SERIES_MAX, decay_factors, n_substeps, rotate
from plant.mechanics import MC_B, MC_INV_J, MC_LOAD_QUAD, MC_ROTOR, constants


def test_rotate_is_exact_to_rounding_on_both_branches():
    rng = np.random.default_rng(5)
    angles = rng.uniform(-math.pi, math.pi, 400)
    deltas = np.concatenate([rng.uniform(-ROTATE_SERIES_MAX, ROTATE_SERIES_MAX, 20),
                             [0.0, 1e-12, -1e-12, 0.99 * ROTATE_SERIES_MAX,
                              -0.99 * ROTATE_SERIES_MAX, ROTATE_SERIES_MAX, 0.5, -3.0]])
    worst = 0.0
    for a in angles:
        for d in deltas:
            c, s = rotate(math.cos(a), math.sin(a), d)
            worst = max(worst, abs(c - math.cos(a + d)), abs(s - math.sin(a + d)))
    assert worst < 2e-15, worst
    # a chain of small rotations (as across the stages and sub-steps of a tick) stays on
    # the unit circle and on the angle
    c, s = 1.0, 0.0
    for _ in range(1000):
        c, s = rotate(c, s, 0.04)
    assert abs(c - math.cos(40.0)) < 1e-12 and abs(s - math.sin(40.0)) < 1e-12
    assert abs(c * c + s * s - 1.0) < 1e-13


def test_substeps_cover_the_segment_with_at_most_h_max():
    assert n_substeps(100e-6, 50e-6) == 2
    assert n_substeps(100e-6, 100e-6) == 1
    assert n_substeps(30e-6, 100e-6) == 1
    assert n_substeps(100e-6 + 1e-12, 50e-6) == 3


def test_constant_tuples_hold_the_packed_values():
    plant = Plant({"kind": "srm", "r": 4.0, "l0": 0.04, "l1": 0.01, "n_r": 6},
                  mechanics={"j": 0.002, "b": 0.003}, load={"quadratic": 1e-5})
    q = srm._constants(plant.p)
    assert q[srm.Q_R] == 4.0 and q[srm.Q_L0] == 0.04 and q[srm.Q_L1] == 0.01
    assert q[srm.Q_NR] == 6.0 and q[srm.Q_HMAX] == srm.DEFAULT_H_MAX["average"]
    mc = constants(plant.p)
    assert mc[MC_INV_J] == 1.0 / 0.002 and mc[MC_B] == 0.003 and mc[MC_LOAD_QUAD] == 1e-5
    assert mc[MC_ROTOR] == layout.ROTOR_FREE
    q = synrm._constants(Plant({"kind": "synrm", "p0": 6}).p)
    assert q[synrm.Q_PP] == 3.0 and q[synrm.Q_HMAX] == synrm.DEFAULT_H_MAX["average"]
    # an explicit h_max wins over the per-model default
    assert Plant({"kind": "srm"}, h_max=20e-6).p[layout.P_HMAX] == 20e-6
    assert Plant({"kind": "srm"}, converter={"model": "switching"}).p[layout.P_HMAX] == \
        srm.DEFAULT_H_MAX["switching"]


def test_decay_factors_are_the_exact_exponentials_on_both_branches():
    h = 100e-6
    x_max = PHI_SERIES_MAX / (0.5 * h)   # [1/s] the series' limit on the decay rate
    rates = [0.0, 1e-9, -1e-9, 250.0, -3000.0, 0.99 * x_max, -0.99 * x_max, x_max, 3 * x_max,
             -5 * x_max]
    for a in rates:
        e2, g2, e1, g1 = decay_factors(a, h)
        for e, g, t in ((e2, g2, 0.5 * h), (e1, g1, h)):
            exact_e = math.exp(-a * t)
            exact_g = t if a == 0.0 else -math.expm1(-a * t) / a
            assert abs(e - exact_e) <= 4e-16 * exact_e, (a, t)
            assert abs(g - exact_g) <= 4e-16 * exact_g, (a, t)
    assert decay_factors(0.0, h) == (1.0, 0.5 * h, 1.0, h)   # the classic RK4 weights
    # E q + G b is the exact solution of q' = -a q + b: an R-L circuit's step response
    r, ind, u = 5.0, 0.02, 40.0
    _, _, e, g = decay_factors(r / ind, h)
    assert e * 0.0 + g * u == pytest.approx(u / r * (1 - math.exp(-r / ind * h)) * ind, rel=1e-15)
