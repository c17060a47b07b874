"""The motor kernels' angle memo (plant.angle_memo): the cosine and sine of the electrical
angle carried from tick to tick in p, instead of libm's sin and cos every tick.

Each motor's step must leave the memo at the angle it reached, with a pair equal to libm's
to rounding; the next tick must start from that pair (not from libm); an angle moved from
outside must get libm's pair; and over a long run the carried pair must not drift.
"""
import math

import numpy as np
import pytest

from plant import Plant
from plant import layout as L
from plant.angle_memo import angle_cs

# (motor, its angle's index in x, electrical angle per mechanical radian)
MOTORS = {"srm": (4, 8.0), "synrm": (3, 2.0)}


def _plant(kind, model="average", speed=150.0):
    return Plant({"kind": kind}, converter={"v_dc": 300.0, "model": model},
                 mechanics={"rotor": "driven", "driven_speed": speed, "theta0": 0.4})


def _voltages(kind):
    # a phase voltage pattern that drives current in both motors (positive on phase a)
    return np.array([60.0, -30.0, -30.0]) if kind == "synrm" else np.array([60.0, 0.0, 0.0])


@pytest.mark.parametrize("kind", sorted(MOTORS))
@pytest.mark.parametrize("model", ["average", "switching"])
def test_a_step_leaves_the_angle_it_reached_with_libms_pair(kind, model):
    index, scale = MOTORS[kind]
    plant = _plant(kind, model)
    u = _voltages(kind)
    for _ in range(50):
        plant.measure()
        plant.step_voltages(u)
        theta = plant.x[index]
        assert plant.p[L.P_MEMO_THETA] == theta
        assert abs(plant.p[L.P_MEMO_COS] - math.cos(scale * theta)) < 1e-14
        assert abs(plant.p[L.P_MEMO_SIN] - math.sin(scale * theta)) < 1e-14
    assert plant.x[index] > 0.4 + 0.9 * 50 * 100e-6 * 150.0   # the rotor turned


@pytest.mark.parametrize("kind", sorted(MOTORS))
def test_the_next_tick_starts_from_the_memo(kind):
    # a pair deliberately wrong (the angle a quarter turn on) at the memo's own angle must
    # change the next tick: the step reads it instead of calling libm
    index, _ = MOTORS[kind]
    u = _voltages(kind)
    runs = []
    for spoil in (False, True):
        plant = _plant(kind)
        for _ in range(20):
            plant.step_voltages(u)
        if spoil:
            c, s = plant.p[L.P_MEMO_COS], plant.p[L.P_MEMO_SIN]
            plant.p[L.P_MEMO_COS], plant.p[L.P_MEMO_SIN] = -s, c
        plant.step_voltages(u)
        runs.append(plant.x.copy())
    assert runs[0][index] == pytest.approx(runs[1][index])     # the angle is the speed's
    assert np.max(np.abs(runs[0][:2] - runs[1][:2])) > 1e-3    # the currents are not


@pytest.mark.parametrize("kind", sorted(MOTORS))
def test_an_angle_moved_from_outside_gets_libms_pair(kind):
    index, scale = MOTORS[kind]
    plant = _plant(kind)
    for _ in range(5):
        plant.step_voltages(_voltages(kind))
    plant.x[index] = 1.234
    c, s = angle_cs(plant.x[index], scale, plant.p)
    assert (c, s) == (math.cos(scale * 1.234), math.sin(scale * 1.234))   # bit for bit
    assert plant.p[L.P_MEMO_THETA] == 1.234
    # and theta = 0 is never served from the memo (+0 and -0 compare equal)
    plant.p[L.P_MEMO_THETA] = 0.0
    plant.p[L.P_MEMO_SIN] = 0.5
    assert angle_cs(-0.0, scale, plant.p) == (1.0, -0.0)


@pytest.mark.parametrize("kind", sorted(MOTORS))
def test_the_carried_pair_does_not_drift_over_a_long_run(kind):
    # 20,000 ticks (2 s) at 150 rad/s: 480 electrical turns of the SRM, each tick one more
    # rotation of the pair; it stays on libm's values and on the unit circle
    index, scale = MOTORS[kind]
    plant = _plant(kind)
    u = _voltages(kind)
    worst = 0.0
    for k in range(20_000):
        plant.step_voltages(u)
        if k % 1000 == 999:
            theta = plant.x[index]
            c, s = plant.p[L.P_MEMO_COS], plant.p[L.P_MEMO_SIN]
            worst = max(worst, abs(c - math.cos(scale * theta)), abs(s - math.sin(scale * theta)),
                        abs(math.hypot(c, s) - 1.0))
    assert plant.x[index] > 0.4 + 0.99 * 2.0 * 150.0
    assert worst < 1e-12


def test_forgetting_the_memo_changes_results_only_in_the_last_bits():
    # the SynRM on the inverter, a random switching state per tick then all off (the diode
    # segments take libm's pair again): with the memo forgotten before every measure the
    # states agree with the carried ones to rounding
    from plant import layout

    rng = np.random.default_rng(7)
    gates = np.zeros((400, 4), np.int32)
    gates[:, 0] = rng.integers(0, 8, 400)   # STATE kind: a random switching state per tick
    gates[:, 3] = 0b011
    gates[300:, 3] = 0                       # then all off: the diodes conduct
    runs = []
    for forget in (False, True):
        plant = Plant({"kind": "synrm"}, converter={"v_dc": 150.0, "model": "switching"},
                      mechanics={"theta0": 0.3})
        x = []
        for g in gates:
            if forget:
                plant.p[layout.P_MEMO_THETA] = np.nan
            plant.measure()
            plant.step(g)
            x.append(plant.x.copy())
        runs.append(np.array(x))
    carried, fresh = runs
    assert np.max(np.abs(carried - fresh)) < 1e-10 * np.max(np.abs(fresh))
    assert np.max(np.abs(carried[:300, 0])) > 0.5
    assert np.hypot(*carried[-1, :2]) < 0.6 * np.hypot(*carried[299, :2])   # through the diodes
