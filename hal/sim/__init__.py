"""The simulated seat: plant models, rheostat motor, sensors, faults and floor excitations.

Names are imported lazily (PEP 562), so ``import hal.sim.params`` (the config schema) does not
pay for numba; the kernels compile (or load from cache) on first use of the plant.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "SimSeatParams": "hal.sim.params",
    "IntegratedParams": "hal.sim.params",
    "SimplifiedParams": "hal.sim.params",
    "EndStopParams": "hal.sim.params",
    "RheostatParams": "hal.sim.params",
    "ChannelSensorParams": "hal.sim.params",
    "SensorsParams": "hal.sim.params",
    "ChannelFaultParams": "hal.sim.params",
    "RheostatStuckParams": "hal.sim.params",
    "FaultsParams": "hal.sim.params",
    "Plant": "hal.sim.plant",
    "OUT_COLUMNS": "hal.sim.plant",
    "advance_integrated": "hal.sim.plant",
    "advance_simplified": "hal.sim.plant",
    "imposed_deflection": "hal.sim.plant",
    "equivalent_damping": "hal.sim.plant",
    "generator_damping": "hal.sim.plant",
    "simplified_stiffness": "hal.sim.plant",
    "simplified_damping": "hal.sim.plant",
    "SensorModel": "hal.sim.sensors",
    "SimulatedSeat": "hal.sim.seat",
    "SeatTruth": "hal.sim.seat",
    "Excitation": "hal.sim.excitation",
    "ExcitationParams": "hal.sim.excitation",
    "make_excitation": "hal.sim.excitation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hal.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
