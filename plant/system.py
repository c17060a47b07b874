"""`Plant`: one motor + converter + mechanics + load + sensors, built from a scenario.

The harness's plant node drives exactly this object, once per tick:

    plant = Plant.from_scenario(motor, mechanics, load, converter, sensors, seed=1, tick=100e-6)
    codes = plant.sample()      # int32[6] at t_k: [adc_ia, adc_ib, adc_ic, adc_vdc, enc, status]
    plant.step(gate)            # integrate [t_k, t_k+1] under gate (int32[4])
    plant.t, plant.x, plant.outputs

For compiled batch loops it exposes the njit kernels (`kernel_step`, `kernel_measure`,
`kernel_sample`, `kernel_step_voltages`) and the arrays they take (`x`, `p`, `sp`, `rng`,
`y`, `m`, `codes`). Sits above the motor modules; `plant.openloop` builds on it.
"""
from __future__ import annotations

import numpy as np

from plant import layout, sensors, srm, synrm
from plant.converters import ConverterParams
from plant.mechanics import LoadParams, MechanicsParams
from plant.sensors import SensorParams

MOTORS = {"srm": (srm, srm.SrmParams), "synrm": (synrm, synrm.SynrmParams)}


def build_params(motor: dict, mechanics: dict | None = None, load: dict | None = None,
                 converter: dict | None = None, h_max: float | None = None):
    """(motor module, motor params, ConverterParams, MechanicsParams, LoadParams, p).

    From the scenario's [motor], [mechanics], [load], [converter] tables (dicts; missing
    keys take their defaults, unknown keys are refused with a ValueError naming them).
    h_max [s]: the longest RK4 sub-step (the motor module's DEFAULT_H_MAX for the
    converter model if None).
    """
    if not isinstance(motor, dict):
        raise ValueError(f"motor: must be a table, got {motor!r}")
    kind = motor.get("kind")
    if kind not in MOTORS:
        raise ValueError(f"motor.kind: must be one of {', '.join(map(repr, MOTORS))}, got {kind!r}")
    module, params_cls = MOTORS[kind]
    motor_params = params_cls.from_dict(motor)
    conv = ConverterParams.from_dict(converter or {}, motor=kind)
    mech = MechanicsParams.from_dict(mechanics or {}, motor=kind)
    ld = LoadParams.from_dict(load or {})
    h = module.DEFAULT_H_MAX[conv.model] if h_max is None else float(h_max)
    if not 0.0 < h <= 1.0:
        raise ValueError(f"h_max: must be in (0, 1] s, got {h_max!r}")
    p = layout.assemble(motor_params.pack(), conv.pack(h), mech.pack(), ld.pack(), ld.pack_steps())
    return module, motor_params, conv, mech, ld, p


class Plant:
    """The plant of one run: state, packed parameters, sensors and time."""

    def __init__(self, motor: dict, mechanics: dict | None = None, load: dict | None = None,
                 converter: dict | None = None, sensors_cfg: dict | None = None, *,
                 seed: int = 0, tick: float = 100e-6, h_max: float | None = None):
        if isinstance(tick, bool) or not isinstance(tick, (int, float)) or not 0.0 < tick < 1.0:
            raise ValueError(f"scenario.tick: must be a number in (0, 1) s, got {tick!r}")
        (self.module, self.motor_params, self.converter_params, self.mechanics_params,
         self.load_params, self.p) = build_params(motor, mechanics, load, converter, h_max)
        self.sensor_params = SensorParams.from_dict(sensors_cfg or {})
        self.sp = self.sensor_params.pack()
        self.rng = sensors.new_rng(seed)
        self.tick = float(tick)
        self.state_names = self.module.STATE_NAMES
        self.output_names = self.module.OUTPUT_NAMES
        self.kernel_step = self.module.step
        self.kernel_step_voltages = self.module.step_voltages
        self.kernel_measure = self.module.measure
        self.kernel_sample = sensors.sample
        self.x = self.module.initial_state(self.mechanics_params)
        self.y = np.zeros(len(self.output_names))
        self.m = np.zeros(5)
        self.codes = np.zeros(6, dtype=np.int32)
        self.k = 0   # ticks done

    @classmethod
    def from_scenario(cls, motor, mechanics=None, load=None, converter=None, sensors=None, *,
                      seed=0, tick=100e-6, h_max=None) -> "Plant":
        return cls(motor, mechanics, load, converter, sensors, seed=seed, tick=tick, h_max=h_max)

    @property
    def t(self) -> float:
        """[s] the plant's time: the start of the next tick."""
        return self.k * self.tick

    @property
    def outputs(self) -> np.ndarray:
        """The last tick's outputs, named by `output_names`."""
        return self.y

    def step(self, gate: np.ndarray) -> None:
        """Integrate one tick under gate (int32[4] = [cmp_a, cmp_b, cmp_c, mode])."""
        self.kernel_step(self.x, self.p, gate, self.k * self.tick, self.tick, self.y)
        self.k += 1

    def step_voltages(self, u: np.ndarray) -> None:
        """Integrate one tick with phase voltages u (float64[3] [V]) held constant."""
        self.kernel_step_voltages(self.x, self.p, u, self.k * self.tick, self.tick, self.y)
        self.k += 1

    def measure(self) -> np.ndarray:
        """[i_a, i_b, i_c, v_dc, theta_M] now (a view, overwritten by the next call)."""
        self.kernel_measure(self.x, self.p, self.m)
        return self.m

    def sample(self) -> np.ndarray:
        """int32[6] sensor codes at the current instant (a view, overwritten next call)."""
        self.kernel_measure(self.x, self.p, self.m)
        self.kernel_sample(self.m, self.sp, self.rng, self.codes)
        return self.codes
