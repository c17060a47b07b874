"""hil plant: the physics side of the emulator.

Motors (`srm`, `synrm`), power converters and the centre-aligned PWM carrier
(`converters`), inertia, friction and load (`mechanics`), sensors (`sensors`), the
fixed-step integration helpers (`integrate`), the packed parameter layout (`layout`), the
`Plant` object the harness's plant node drives (`system`) and an open-loop API for tests
and studies (`openloop`).

It imports numpy and numba only, never `firmware` or `hil`: the firmware meets the plant
only through frames (ADC codes, encoder counts, gate commands).
"""
from plant.system import Plant, build_params

__all__ = ["Plant", "build_params"]
