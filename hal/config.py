"""The ``hal`` section of a config file: which backend serves each role, and their sections.

::

    hal:
      sensors: can          # backend of the SensorSource (a name from hal.registry)
      rheostat: serial      # backend of the RheostatDrive
      can: {...}            # one section per backend, declared by the backend itself
      serial: {...}
      sim: {...}            # may stay in the file unused (the bench's plant process reads it)

Every section present is validated against its backend's parameter dataclass (imported on
demand, so a CAN + serial file never imports the simulated seat); the sections of the chosen
backends take their defaults when absent. Nothing here knows any particular backend.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hal import registry
from hal.base import HalInitError
from hal.params import ConfigError, param

#: Keys of the ``hal`` section that are not backend sections.
ROLE_KEYS: tuple[str, ...] = ("sensors", "rheostat")
#: Keys of older files, with what replaced them.
_MOVED = {
    "backend": "hal.backend is now two keys: hal.sensors and hal.rheostat (e.g. both 'sim')",
    "excitation": "the floor excitation belongs to the simulated seat: move it to "
    "hal.sim.excitation",
}


def _section(name: str, value: Any, key: str) -> Any:
    """Backend ``name``'s section from ``value``; a backend that cannot be loaded (a broken
    plugin, a missing library) is a ConfigError of ``key``."""
    try:
        return registry.build_section(name, value, key)
    except HalInitError as exc:
        raise ConfigError(key, str(exc)) from None


@dataclass(frozen=True)
class HalConfig:
    """Which hardware provides the seat (per role), and each named backend's settings."""

    sensors: str = param("sim", doc="backend providing the sensor samples (hal.registry names)")
    rheostat: str = param("sim", doc="backend driving the rheostat motor (hal.registry names)")
    sections: Mapping[str, Any] = field(
        default_factory=lambda: {"sim": registry.params_class("sim")()},
        metadata={"sections": True},
    )

    @classmethod
    def __schema_build__(cls, data: Any, prefix: str = "hal") -> HalConfig:
        """Build from the ``hal`` mapping of a file (see the module docstring)."""
        data = {} if data is None else data
        where = prefix or "hal"
        if not isinstance(data, Mapping):
            raise ConfigError(where, "expected a mapping of options")
        roles: dict[str, str] = {}
        for role in ROLE_KEYS:
            value = data.get(role, "sim")
            key = f"{where}.{role}"
            if not isinstance(value, str):
                raise ConfigError(key, f"expected a backend name ({', '.join(registry.names())})")
            if not registry.known(value):
                known = ", ".join(registry.names())
                raise ConfigError(key, f"expected one of {known}; got {value!r}")
            if role not in registry.entry(value).roles:
                raise ConfigError(key, f"backend {value!r} cannot provide the {role}")
            roles[role] = value
        sections: dict[str, Any] = {}
        for name, value in data.items():
            key = f"{where}.{name}"
            if name in ROLE_KEYS:
                continue
            if name in _MOVED:
                raise ConfigError(key, f"unknown option: {_MOVED[name]}")
            if not isinstance(name, str) or not registry.known(name):
                valid = ", ".join((*ROLE_KEYS, *registry.names()))
                raise ConfigError(key, f"unknown option (valid here: {valid})")
            sections[name] = _section(name, value, key)
        for name in roles.values():
            if name not in sections:
                sections[name] = _section(name, {}, f"{where}.{name}")
        return cls(roles["sensors"], roles["rheostat"], sections)

    @property
    def backends(self) -> tuple[str, ...]:
        """The backends in use, sensors' first, each once."""
        return tuple(dict.fromkeys((self.sensors, self.rheostat)))

    def section(self, name: str) -> Any:
        """The section of backend ``name`` (its defaults when the file has none)."""
        found = self.sections.get(name)
        return found if found is not None else registry.params_class(name)()

    @property
    def sim(self) -> Any:
        """The simulated seat's section (``simulate``/``evaluate`` and the bench use it)."""
        return self.section("sim")

    def with_section(self, name: str, params: Any) -> HalConfig:
        """A copy with backend ``name``'s section replaced by ``params``."""
        return dataclasses.replace(self, sections={**self.sections, name: params})
