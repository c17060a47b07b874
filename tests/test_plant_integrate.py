"""The integrator's building blocks (plant/integrate.py) and the kernels' hot-path inputs.

`rotate` replaces the libm cosine and sine of every RK4 stage in both motor kernels, so it
must be exact to float64 rounding: the series branch (|delta| < ROTATE_SERIES_MAX) and the
libm branch both, on either side of the threshold. The constant tuples the kernels take
instead of the packed array must hold the packed values.
"""
import math

import numpy as np

from plant import Plant, layout, srm, synrm
from plant.integrate import ROTATE_SERIES_MAX, n_substeps, rotate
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
