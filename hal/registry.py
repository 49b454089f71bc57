"""HAL backends by name, imported on first use (the way python-can picks an interface).

A backend is a package under ``hal/`` (or any installed module) that provides up to two
*roles*: ``sensors`` (a :class:`hal.base.SensorSource`) and ``rheostat`` (a
:class:`hal.base.RheostatDrive`). A config chooses the backend of each role separately::

    hal:
      sensors: can        # the sensor frames arrive over CAN
      rheostat: serial    # the rheostat motor controller is on a serial line
      can: {...}          # each backend's own section, declared with hal.params.param
      serial: {...}

Each registry entry names two things, both as ``"module:attribute"``:

* ``params``: the frozen dataclass of the backend's config section. Its module must be cheap to
  import (no driver libraries, no numba): loading a config imports only these.
* ``factory``: ``create(role, params, ctx) -> SensorSource | RheostatDrive``, imported only when
  a device is built. A backend that serves both roles from one device (the simulated seat) keeps
  it in ``ctx.shared[name]`` and returns the same object for both.

Third-party backends register through the ``regenctl.hal_backends`` entry-point group (value
``"module:params_attr module:factory_attr"``) or :func:`register`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from hal.base import Clock, HalInitError, RheostatDrive, SensorSource

#: The two roles a backend can fill.
ROLES: tuple[str, ...] = ("sensors", "rheostat")
ENTRY_POINT_GROUP = "regenctl.hal_backends"


@dataclass(frozen=True)
class BackendEntry:
    """Where a backend's config section and device factory live."""

    name: str
    params: str  # "module:Class" of the config-section dataclass
    factory: str  # "module:function" create(role, params, ctx)
    roles: tuple[str, ...] = ROLES
    doc: str = ""


_BUILTIN: dict[str, BackendEntry] = {
    "sim": BackendEntry(
        "sim",
        "hal.sim.params:SimSeatParams",
        "hal.sim.backend:create",
        ROLES,
        "the simulated seat, in-process (plant, rheostat motor, sensors, faults, excitation)",
    ),
    "can": BackendEntry(
        "can",
        "hal.can.params:CanParams",
        "hal.can.backend:create",
        ROLES,
        "CAN bus through python-can, frames from a DBC file (cantools)",
    ),
    "serial": BackendEntry(
        "serial",
        "hal.serial.params:SerialParams",
        "hal.serial.backend:create",
        ("rheostat",),
        "rheostat motor controller on a serial line (pyserial URL)",
    ),
}
_EXTRA: dict[str, BackendEntry] = {}
_entry_points_loaded = False


def register(entry: BackendEntry) -> None:
    """Add (or replace) a backend."""
    _EXTRA[entry.name] = entry


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        params, _, factory = ep.value.partition(" ")
        if ep.name not in _BUILTIN and params and factory:
            _EXTRA.setdefault(ep.name, BackendEntry(ep.name, params, factory.strip()))


def entries() -> Mapping[str, BackendEntry]:
    """Every known backend by name (built-in first)."""
    _load_entry_points()
    return {**_BUILTIN, **_EXTRA}


def names() -> tuple[str, ...]:
    """Names of the known backends."""
    return tuple(entries())


def _find(name: str) -> BackendEntry | None:
    """The backend ``name`` or None. The installed distributions are searched for plugins
    (importlib.metadata, tens of ms) only for a name that is neither built in nor registered."""
    found = _EXTRA.get(name) or _BUILTIN.get(name)
    if found is None and not _entry_points_loaded:
        _load_entry_points()
        found = _EXTRA.get(name)
    return found


def known(name: str) -> bool:
    """Whether ``name`` is a backend (built in, registered or an installed plugin)."""
    return _find(name) is not None


def entry(name: str) -> BackendEntry:
    """The backend ``name``; HalInitError naming the known ones otherwise."""
    found = _find(name)
    if found is None:
        raise HalInitError(f"unknown HAL backend {name!r} (known: {', '.join(names())})")
    return found


def _resolve(ref: str) -> Any:
    module, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise HalInitError(f"cannot import {ref}: {exc}") from exc


def params_class(name: str) -> type:
    """The dataclass of backend ``name``'s config section (imports only its params module)."""
    return _resolve(entry(name).params)


@dataclass
class BuildContext:
    """What a factory may need besides its own section.

    Attributes:
        clock: the loop's clock (a simulated backend follows it; drivers use it for freshness).
        period_s: the control period, s.
        log: a structlog-style logger, or None.
        record_truth: simulated backends only: keep the true state for evaluation.
        options: backend-specific extras, keyed ``"<backend>.<what>"`` (for example
            ``"sim.excitation"``: an excitation replacing the configured one).
        shared: devices already built, by backend name (one device serving both roles).
    """

    clock: Clock
    period_s: float = 0.01
    log: Any = None
    record_truth: bool = False
    options: dict[str, Any] = field(default_factory=dict)
    shared: dict[str, Any] = field(default_factory=dict)


def create(role: str, name: str, params: Any, ctx: BuildContext) -> SensorSource | RheostatDrive:
    """Build the device of ``role`` from backend ``name`` with its section ``params``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    e = entry(name)
    if role not in e.roles:
        raise HalInitError(
            f"HAL backend {name!r} cannot provide {role} (only {', '.join(e.roles)})"
        )
    factory: Callable[[str, Any, BuildContext], Any] = _resolve(e.factory)
    device = factory(role, params, ctx)
    want = SensorSource if role == "sensors" else RheostatDrive
    if not isinstance(device, want):
        raise HalInitError(f"HAL backend {name!r} gave {type(device).__name__} for {role}")
    return device
