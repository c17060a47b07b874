"""Plant parameters: defaults, clear one-line errors, packing; SRM average vs switching."""
import numpy as np
import pytest

from plant import Plant
from plant.converters import ConverterParams
from plant.mechanics import LoadParams, MechanicsParams
from plant.openloop import run_gates
from plant.srm import SrmParams
from plant.synrm import SynrmParams


def test_paper_defaults():
    s = SrmParams()
    assert (s.r, s.l0, s.l1, s.n_r, s.psi_s) == (5.0, 0.030, 0.020, 8, 0.25)
    q = SynrmParams()
    assert (q.r_s, q.l_d, q.l_q, q.p0) == (2.0, 0.148, 0.0672, 4)
    m = MechanicsParams.from_dict({}, motor="synrm")
    assert (m.j, m.b) == (0.00239, 0.012)
    assert ConverterParams.from_dict({}, motor="synrm").v_dc == 150.0


@pytest.mark.parametrize("section, cls, message", [
    ({"l1": 0.04}, SrmParams, r"motor.l1: must be < motor.l0 \(0.03\), got 0.04"),
    ({"l1": 0.03}, SrmParams, r"motor.l1: must be < motor.l0"),
    ({"l0": -0.01}, SrmParams, r"motor.l0: must be > 0"),
    ({"l_q": -0.1}, SynrmParams, r"motor.l_q: must be > 0"),
    ({"p0": 3}, SynrmParams, r"motor.p0: must be an even"),
    ({"flux_model": "cubic"}, SrmParams, r"motor.flux_model: must be one of"),
    ({"l2": 0.01}, SrmParams, r"motor.l2: unknown key"),
    ({"n_r": 8.0}, SrmParams, r"motor.n_r: must be an integer"),
])
def test_invalid_motor_parameters_are_refused_by_name(section, cls, message):
    with pytest.raises(ValueError, match=message):
        cls.from_dict(section)


def test_invalid_plant_sections_are_refused_by_name():
    with pytest.raises(ValueError, match="mechanics.rotor: must be one of"):
        Plant({"kind": "srm"}, mechanics={"rotor": "stuck"})
    with pytest.raises(ValueError, match="mechanics.j: must be > 0"):
        Plant({"kind": "srm"}, mechanics={"j": 0.0})
    with pytest.raises(ValueError, match="load.step_values: need one value per step time"):
        LoadParams.from_dict({"step_times": [1.0], "step_values": []})
    with pytest.raises(ValueError, match="load.step_times: must be increasing"):
        LoadParams.from_dict({"step_times": [1.0, 0.5], "step_values": [1, 2]})
    with pytest.raises(ValueError, match="converter.model: must be one of"):
        Plant({"kind": "srm"}, converter={"model": "exact"})
    with pytest.raises(ValueError, match="converter.kind: motor 'srm' needs 'asymmetric_bridge'"):
        Plant({"kind": "srm"}, converter={"kind": "two_level"})
    with pytest.raises(ValueError, match="converter.v_dc: must be > 0"):
        Plant({"kind": "synrm"}, converter={"v_dc": -1.0})
    with pytest.raises(ValueError, match="motor.kind: must be one of"):
        Plant({"kind": "bldc"})
    with pytest.raises(ValueError, match="converter.vdc: unknown key"):
        Plant({"kind": "synrm"}, converter={"vdc": 100.0})


def test_pack_layout_round_trip():
    plant = Plant({"kind": "srm", "l0": 0.04, "flux_model": "saturating"},
                  converter={"v_dc": 120.0, "model": "switching"},
                  mechanics={"j": 0.003, "rotor": "driven", "driven_speed": 5.0},
                  load={"constant": 0.3, "step_times": [0.1, 0.2], "step_values": [1.0, 0.5]})
    from plant import layout as L, srm
    p = plant.p
    assert p[srm.P_L0] == 0.04 and p[srm.P_FLUX] == 1.0
    assert p[L.P_VDC] == 120.0 and p[L.P_MODEL] == L.MODEL_SWITCHING
    assert p[L.P_J] == 0.003 and p[L.P_ROTOR] == L.ROTOR_DRIVEN and p[L.P_DRIVEN_SPEED] == 5.0
    assert p[L.P_NSTEPS] == 2 and list(p[L.STEPS:]) == [0.1, 0.2, 1.0, 1.5]
    assert plant.x[3] == 5.0


def test_srm_average_mode_matches_switching_mode():
    n = 300
    k = np.arange(n)
    gates = np.zeros((n, 4), np.int32)
    gates[:, 0] = np.round(5000 * (0.65 + 0.1 * np.sin(2 * np.pi * k / 100)))
    gates[:, 1] = 3100
    gates[:, 2] = 0          # off: stays at zero
    gates[:, 3] = 1
    # from zero current the switching phase is blocked until its first +Vdc edge: more
    # volt-seconds than the average model in the first tick
    first = run_gates(Plant({"kind": "srm"}, converter={"model": "switching", "v_dc": 100.0}), gates[:1])
    d = gates[:, 0] / 5000
    assert first.output("u_a")[0] == pytest.approx(100.0 * (d[0] - (1 - d[0]) / 2), rel=1e-12)
    # so compare from conducting phases (2 A in a and b)
    plants = [Plant({"kind": "srm"}, converter={"model": model, "v_dc": 100.0})
              for model in ("switching", "average")]
    for plant in plants:
        plant.x[:2] = 2.0
    sw, av = (run_gates(plant, gates) for plant in plants)
    # the same mean voltages while conducting: (2 d - 1) Vdc
    assert np.allclose(sw.output("u_a"), (2 * d - 1) * 100.0, atol=1e-9)
    assert np.allclose(av.output("u_a"), sw.output("u_a"), atol=1e-9)
    i_amp = np.max(sw.state("i_a"))
    assert i_amp > 2.0
    # centred PWM: the valley sample is the period mean to second order in the ripple
    assert np.max(abs(sw.x[:, :2] - av.x[:, :2])) < 0.01 * i_amp
    assert np.all(sw.state("i_c") == 0.0) and np.all(av.state("i_c") == 0.0)
    assert abs(sw.state("w_M")[-1] - av.state("w_M")[-1]) < 0.01 * abs(sw.state("w_M")[-1])
