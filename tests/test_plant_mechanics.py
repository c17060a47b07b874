"""Mechanics and load of the plant: locked and driven rotor, load steps, friction."""
import numpy as np
import pytest

from plant import Plant
from plant.openloop import run_voltages

TS = 100e-6


def test_locked_rotor_holds_angle_and_speed():
    plant = Plant({"kind": "srm"}, mechanics={"rotor": "locked", "theta0": 0.07})
    res = run_voltages(plant, np.tile([50.0, 50.0, 0.0], (200, 1)))
    assert np.all(res.state("w_M") == 0.0) and np.all(res.state("theta_M") == 0.07)
    assert np.max(abs(res.output("T_e"))) > 0.1      # torque is produced, nothing moves
    # the locked-rotor current is the plain R-L step of L_a(theta0)
    l_a = 0.030 - 0.020 * np.cos(8 * 0.07)
    t = res.t
    assert res.state("i_a") == pytest.approx(10.0 * (1 - np.exp(-t * 5.0 / l_a)), abs=1e-8)


def test_driven_rotor_turns_at_the_driven_speed():
    plant = Plant({"kind": "synrm"}, mechanics={"rotor": "driven", "driven_speed": 30.0})
    res = run_voltages(plant, np.tile([40.0, -20.0, -20.0], (300, 1)))
    assert np.all(res.state("w_M") == 30.0)
    assert res.state("theta_M")[-1] == pytest.approx(30.0 * res.t[-1], rel=1e-12)
    # the stator sees a rotating rotor: i_q is driven by the speed voltage
    assert np.max(abs(res.state("i_q"))) > 0.05


def test_load_steps_free_rotor_follows_the_torque_balance():
    # no current: J dw/dt = -T_L - b w with T_L = 0.1 + steps (+0.5 at 5 ms, -0.2 at 12.35 ms)
    load = {"constant": 0.1, "step_times": [5e-3, 12.35e-3], "step_values": [0.5, -0.2]}
    plant = Plant({"kind": "srm"}, mechanics={"j": 0.002}, load=load)
    res = run_voltages(plant, np.zeros((200, 3)))
    t = res.t
    # the step inside a tick (12.35 ms) is an integration boundary: exact ramp
    w_exact = -(0.1 * t + 0.5 * np.clip(t - 5e-3, 0, None) - 0.2 * np.clip(t - 12.35e-3, 0, None)) / 0.002
    assert res.state("w_M") == pytest.approx(w_exact, abs=1e-12)
    tick_of_step = int(12.35e-3 / TS)
    mean_tl = res.output("T_L")[tick_of_step]
    assert mean_tl == pytest.approx(0.6 - 0.2 * 0.5, rel=1e-9)   # half the tick after the step


def test_viscous_and_quadratic_load_decelerate_as_the_ode():
    from scipy.integrate import solve_ivp
    plant = Plant({"kind": "synrm"}, mechanics={"b": 0.01}, load={"viscous": 0.02, "quadratic": 1e-3})
    plant.x[2] = 100.0
    res = run_voltages(plant, np.zeros((500, 3)))
    j = 0.00239
    sol = solve_ivp(lambda t, w: -(0.03 * w + 1e-3 * w * abs(w)) / j, (0, res.t[-1]), [100.0],
                    rtol=1e-11, atol=1e-12, t_eval=res.t)
    assert res.state("w_M") == pytest.approx(sol.y[0], abs=1e-7)
