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

A plugin that fails (its module raises at import or has a syntax error, an attribute is missing,
its params are not a dataclass whose defaults build, its factory is not callable, raises
anything but a :class:`hal.base.HalError`, or returns the wrong kind of device) raises
:class:`PluginError`, one line naming the plugin, the entry point and the ``module:attr`` that
failed. Nothing of a plugin is imported before a config names it: a broken plugin that no
config uses breaks nothing, and the installed distributions are not even searched while every
name a config uses is built in.
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from hal.base import Clock, HalError, HalInitError, RheostatDrive, SensorSource

#: The two roles a backend can fill.
ROLES: tuple[str, ...] = ("sensors", "rheostat")
ENTRY_POINT_GROUP = "regenctl.hal_backends"


#: :attr:`BackendEntry.origin` of the backends shipped in ``hal``.
BUILT_IN = "built in"


@dataclass(frozen=True)
class BackendEntry:
    """Where a backend's config section and device factory live.

    ``origin``: :data:`BUILT_IN`, or where a plugin came from (``entry point of <dist>``,
    ``register()``); ``problem``: why the entry cannot be used (a malformed entry point), said
    when a config names it.
    """

    name: str
    params: str  # "module:Class" of the config-section dataclass
    factory: str  # "module:function" create(role, params, ctx)
    roles: tuple[str, ...] = ROLES
    doc: str = ""
    origin: str = "register()"
    problem: str = ""

    @property
    def builtin(self) -> bool:
        return self.origin == BUILT_IN


class PluginError(HalInitError):
    """A HAL plugin that cannot be loaded or built: ``HAL plugin '<name>' (<module:attr>;
    <origin>): <what>``. A configuration problem (the config chose it), not the hardware's."""

    def __init__(self, entry: BackendEntry, ref: str, what: str) -> None:
        self.entry = entry
        where = "; ".join(x for x in (ref, entry.origin) if x)
        super().__init__(f"HAL plugin {entry.name!r} ({where}): {' '.join(what.split())}")


_BUILTIN: dict[str, BackendEntry] = {
    "sim": BackendEntry(
        "sim",
        "hal.sim.params:SimSeatParams",
        "hal.sim.backend:create",
        ROLES,
        "the simulated seat, in-process (plant, rheostat motor, sensors, faults, excitation)",
        BUILT_IN,
    ),
    "can": BackendEntry(
        "can",
        "hal.can.params:CanParams",
        "hal.can.backend:create",
        ROLES,
        "CAN bus through python-can, frames from a DBC file (cantools)",
        BUILT_IN,
    ),
    "serial": BackendEntry(
        "serial",
        "hal.serial.params:SerialParams",
        "hal.serial.backend:create",
        ("rheostat",),
        "rheostat motor controller on a serial line (pyserial URL)",
        BUILT_IN,
    ),
}
_EXTRA: dict[str, BackendEntry] = {}
_entry_points_loaded = False
#: Why the installed plugins could not be listed ('' when they could).
_entry_points_error = ""
#: Params classes already checked, by backend name.
_CHECKED: dict[str, type] = {}


def register(entry: BackendEntry) -> None:
    """Add (or replace) a backend."""
    _EXTRA[entry.name] = entry
    _CHECKED.pop(entry.name, None)


def _from_entry_point(ep: Any) -> BackendEntry:
    """The backend of one entry point (its value ``"module:Params module:create"``)."""
    dist = getattr(getattr(ep, "dist", None), "name", None)
    origin = f"entry point {ep.name} = {ep.value!r}" + (f" of {dist}" if dist else "")
    params, _, factory = str(ep.value).strip().partition(" ")
    factory = factory.strip()
    if ":" not in params or ":" not in factory or " " in factory:
        problem = f"the entry point's value must be 'module:Params module:create', got {ep.value!r}"
        return BackendEntry(ep.name, params, factory, origin=origin, problem=problem)
    return BackendEntry(ep.name, params, factory, origin=origin)


def _load_entry_points() -> None:
    global _entry_points_loaded, _entry_points_error
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    try:
        from importlib.metadata import entry_points

        found = list(entry_points(group=ENTRY_POINT_GROUP))
    except Exception as exc:  # a damaged distribution's metadata: no plugins, said when needed
        _entry_points_error = f"{type(exc).__name__}: {exc}"
        return
    for ep in found:
        if ep.name not in _BUILTIN:  # a plugin does not replace a built-in backend
            _EXTRA.setdefault(ep.name, _from_entry_point(ep))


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
        why = f"; the installed plugins could not be listed: {_entry_points_error}"
        raise HalInitError(
            f"unknown HAL backend {name!r} (known: {', '.join(names())})"
            + (why if _entry_points_error else "")
        )
    return found


def _resolve(e: BackendEntry, ref: str) -> Any:
    """The object ``ref`` (``module:attr``) of backend ``e`` names; PluginError (a plugin's) or
    HalInitError (a built-in's: a missing driver library) when it cannot be had."""
    if e.problem:
        raise PluginError(e, "", e.problem)
    module, sep, attr = ref.partition(":")
    if not (sep and module and attr):
        raise PluginError(e, ref, f"expected 'module:attribute', got {ref!r}")
    try:
        loaded = importlib.import_module(module)
    except (Exception, SystemExit) as exc:  # ImportError, SyntaxError, whatever its top raised
        if isinstance(exc, SystemExit) and (type(exc) is not SystemExit or e.builtin):
            raise  # not a plugin's own sys.exit(): a stop signal raises a subclass of it
        if e.builtin and isinstance(exc, ImportError):
            raise HalInitError(f"cannot import {ref}: {exc}") from exc
        raise PluginError(e, ref, f"cannot import {module}: {type(exc).__name__}: {exc}") from exc
    try:
        return getattr(loaded, attr)
    except AttributeError:
        raise PluginError(e, ref, f"module {module} has no attribute {attr!r}") from None


def _checked_params(e: BackendEntry, cls: Any) -> type:
    """``cls`` if it can be a config section: a dataclass whose annotations resolve and whose
    defaults build (a config without the section takes them)."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise PluginError(e, e.params, f"the params are {cls!r:.80}, not a dataclass")
    try:
        typing.get_type_hints(cls)
        cls()
    except Exception as exc:
        raise PluginError(
            e, e.params, f"the params' defaults do not build: {type(exc).__name__}: {exc}"
        ) from exc
    return cls


def params_class(name: str) -> type:
    """The dataclass of backend ``name``'s config section (imports only its params module)."""
    cls = _CHECKED.get(name)
    if cls is None:
        e = entry(name)
        cls = _CHECKED[name] = _checked_params(e, _resolve(e, e.params))
    return cls


def build_section(name: str, data: Any, key: str) -> Any:
    """Backend ``name``'s section built from ``data`` (hal.params.build; ConfigError naming
    ``key``). A plugin whose params cannot take the data any other way is a PluginError."""
    from hal.params import ConfigError, build

    cls = params_class(name)
    try:
        return build(cls, data, prefix=key)
    except ConfigError:
        raise
    except Exception as exc:
        e = entry(name)
        if e.builtin:
            raise
        raise PluginError(e, e.params, f"{key}: {type(exc).__name__}: {exc}") from exc


def verify(name: str) -> None:
    """Import what building backend ``name`` would import, without building anything: its
    params (checked) and, for a plugin, its factory (which must be callable). A built-in
    backend's factory is not imported (its driver libraries are part of the package)."""
    params_class(name)
    e = entry(name)
    if not e.builtin and not callable(_resolve(e, e.factory)):
        raise PluginError(e, e.factory, "the factory is not callable")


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
    factory: Callable[[str, Any, BuildContext], Any] = _resolve(e, e.factory)
    if not callable(factory):
        raise PluginError(e, e.factory, "the factory is not callable")
    try:
        device = factory(role, params, ctx)
    except HalError:
        raise  # the device's own error (missing, refused): the hardware's
    except Exception as exc:
        if e.builtin:
            raise
        raise PluginError(
            e, e.factory, f"building the {role} failed: {type(exc).__name__}: {exc}"
        ) from exc
    want = SensorSource if role == "sensors" else RheostatDrive
    if not isinstance(device, want):
        what = f"gave {type(device).__name__} for {role}, not a {want.__name__}"
        if e.builtin:
            raise HalInitError(f"HAL backend {name!r} {what}")
        raise PluginError(e, e.factory, what)
    return device
