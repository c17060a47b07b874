"""Mechanics and load: inertia, viscous friction, load-torque profile, rotor constraint.

    J dw_M/dt = T_e - T_L - b w_M,   dtheta_M/dt = w_M
    T_L(t, w) = constant + sum of step_values[k] for step_times[k] <= t
                + viscous * w + quadratic * w |w|

Rotor "free" integrates both equations; "locked" holds w_M = 0 and theta_M = theta0;
"driven" holds w_M = driven_speed (an ideal speed source, for identification tests) and
integrates theta_M. Parameters come from the scenario's [mechanics] and [load] sections.
The njit helpers here are called by the motor kernels (`plant.srm`, `plant.synrm`) on the
packed array laid out in `plant.layout`; the load steps are integration boundaries there.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant import layout as L
from plant.kernel import kernel
from plant.validate import choice, number, reject_unknown

ROTORS = ("free", "locked", "driven")

# per-motor defaults of the [mechanics] section (the papers' values)
MECHANICS_DEFAULTS = {
    "srm": {"j": 0.001, "b": 0.0},
    "synrm": {"j": 0.00239, "b": 0.012},
}


@dataclass(frozen=True)
class MechanicsParams:
    """[mechanics]: inertia, viscous friction and the rotor's constraint."""

    j: float = 0.001            # [kg m^2] rotor + load inertia
    b: float = 0.0              # [N m s] viscous friction
    rotor: str = "free"         # "free" | "locked" | "driven"
    driven_speed: float = 0.0   # [rad/s] for rotor = "driven"
    theta0: float = 0.0         # [rad] initial mechanical angle

    def __post_init__(self):
        number("mechanics", "j", self.j, lo=0.0, lo_open=True)
        number("mechanics", "b", self.b, lo=0.0)
        choice("mechanics", "rotor", self.rotor, ROTORS)
        number("mechanics", "driven_speed", self.driven_speed)
        number("mechanics", "theta0", self.theta0)

    @classmethod
    def from_dict(cls, section: dict, motor: str = "srm") -> "MechanicsParams":
        """From a [mechanics] table; defaults of j and b follow the motor ("srm" | "synrm")."""
        reject_unknown("mechanics", section, cls)
        if "kind" in section:
            raise ValueError("mechanics.kind: unknown key")
        return cls(**{**MECHANICS_DEFAULTS.get(motor, {}), **section})

    def pack(self) -> np.ndarray:
        block = np.zeros(8)
        block[L.P_J - L.MECH] = self.j
        block[L.P_B - L.MECH] = self.b
        block[L.P_ROTOR - L.MECH] = ROTORS.index(self.rotor)
        block[L.P_DRIVEN_SPEED - L.MECH] = self.driven_speed
        block[L.P_THETA0 - L.MECH] = self.theta0
        return block

    def initial_speed(self) -> float:
        """[rad/s] w_M at t = 0: the driven speed for a driven rotor, else 0."""
        return self.driven_speed if self.rotor == "driven" else 0.0


@dataclass(frozen=True)
class LoadParams:
    """[load]: load torque = constant + steps + viscous * w + quadratic * w |w|."""

    constant: float = 0.0       # [N m]
    step_times: tuple = field(default=())   # [s] increasing
    step_values: tuple = field(default=())  # [N m] added from each step time on
    viscous: float = 0.0        # [N m s]
    quadratic: float = 0.0      # [N m s^2]

    def __post_init__(self):
        number("load", "constant", self.constant)
        number("load", "viscous", self.viscous, lo=0.0)
        number("load", "quadratic", self.quadratic, lo=0.0)
        for key in ("step_times", "step_values"):
            values = getattr(self, key)
            if not isinstance(values, (list, tuple)):
                raise ValueError(f"load.{key}: must be a list of numbers, got {values!r}")
            for k, v in enumerate(values):
                number("load", f"{key}[{k}]", v)
            object.__setattr__(self, key, tuple(float(v) for v in values))
        if len(self.step_times) != len(self.step_values):
            raise ValueError(f"load.step_values: need one value per step time "
                             f"({len(self.step_times)}), got {len(self.step_values)}")
        for k in range(1, len(self.step_times)):
            if not self.step_times[k] > self.step_times[k - 1]:
                raise ValueError(f"load.step_times: must be increasing, got {list(self.step_times)}")

    @classmethod
    def from_dict(cls, section: dict) -> "LoadParams":
        reject_unknown("load", section, cls)
        if "kind" in section:
            raise ValueError("load.kind: unknown key")
        return cls(**section)

    def pack(self) -> np.ndarray:
        block = np.zeros(4)
        block[L.P_LOAD_CONST - L.LOAD] = self.constant
        block[L.P_LOAD_VISC - L.LOAD] = self.viscous
        block[L.P_LOAD_QUAD - L.LOAD] = self.quadratic
        block[L.P_NSTEPS - L.LOAD] = len(self.step_times)
        return block

    def pack_steps(self) -> np.ndarray:
        """Step times followed by the cumulative step torque from each time on."""
        return np.concatenate([np.asarray(self.step_times, dtype=np.float64),
                               np.cumsum(np.asarray(self.step_values, dtype=np.float64))])


@kernel
def step_torque(p, t):
    """[N m] the sum of the load steps that have occurred at time t (t >= step time)."""
    n = int(p[L.P_NSTEPS])
    value = 0.0
    for k in range(n):
        if t >= p[L.STEPS + k]:
            value = p[L.STEPS + n + k]
        else:
            break
    return value


@kernel
def next_step_time(p, t):
    """[s] the first load step time strictly after t (inf if none): a segment boundary."""
    n = int(p[L.P_NSTEPS])
    for k in range(n):
        if p[L.STEPS + k] > t:
            return p[L.STEPS + k]
    return np.inf


# the mechanics constants as a tuple, for the derivative functions of the motor kernels:
# a tuple of floats is passed by value, where an array argument costs a reference-count
# increment and decrement (atomic) on every call that is not inlined
MC_INV_J, MC_B, MC_ROTOR, MC_LOAD_CONST, MC_LOAD_VISC, MC_LOAD_QUAD = range(6)


@kernel
def constants(p):
    """(1/J, b, rotor mode, load constant, viscous, quadratic) of the packed array p
    (1/J: a multiplication in every derivative instead of a division)."""
    return (1.0 / p[L.P_J], p[L.P_B], p[L.P_ROTOR], p[L.P_LOAD_CONST], p[L.P_LOAD_VISC],
            p[L.P_LOAD_QUAD])


@kernel
def rates(mc, w, torque_e, steps_part):
    """(dw_M/dt [rad/s^2], dtheta_M/dt [rad/s], T_L [N m]) from the `constants` tuple mc:
    T_L = const + steps + visc w + quad w |w|, and the rotor constraint (free, locked,
    driven), on scalars."""
    tl = mc[MC_LOAD_CONST] + steps_part + mc[MC_LOAD_VISC] * w + mc[MC_LOAD_QUAD] * w * abs(w)
    mode = mc[MC_ROTOR]
    if mode == L.ROTOR_FREE:
        return (torque_e - tl - mc[MC_B] * w) * mc[MC_INV_J], w, tl
    if mode == L.ROTOR_LOCKED:
        return 0.0, 0.0, tl
    return 0.0, w, tl  # driven: w is held at driven_speed
