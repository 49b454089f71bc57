"""What a control law is (:class:`Law`) and what a law module declares about it (:class:`LawKind`).

Every law sees the estimated state x1 = h = zs - zv (m), x2 = zs' (seat absolute velocity, m/s)
and h' (m/s). A force law returns the desired force u (N) on the seat mass, which the mapping of
Eq. 21-24 turns into a resistance; a law with ``fixed_re_ohm`` names a resistance directly and
bypasses the mapping; a law with ``plans_resistance`` chooses the resistance itself from the
rheostat's position. Laws are small immutable objects, so swapping one in at a cycle boundary is
a single assignment.

A :class:`LawKind` is everything the rest of the program knows about one law, declared once in
the law's own module: its name, its command-line forms, its parameters (a frozen dataclass of
:func:`hal.params.param` fields: units, bounds, defaults, live flags; they are the law's config
keys, flat in ``control`` or in a section ``control.<section>``), the spec keys that set them,
how it is built, and the box ``regenctl tune`` searches. The config, the command line, the
composition root and the tuner all read it (:mod:`regenctl.runtime.control.laws`).

This module imports the standard library and :mod:`hal.params` only, as must every law module:
the registry imports them all to load a config or print a help text.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
import math
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from regenctl.runtime.control.model import SeatModel


class Law(abc.ABC):
    """A control law. Subclasses are immutable.

    ``fixed_re_ohm`` is None for a force law; a law that names a resistance directly sets it
    and the controller skips the force mapping (its :meth:`force` is then not called).
    """

    __slots__ = ()

    fixed_re_ohm: float | None = None
    #: True for a law that names the resistance itself from the rheostat's position
    #: (``resistance(x1, x2, h_dot, re_now_ohm, step_ohm)``, :class:`~regenctl.runtime.control.lq.
    #: PlannedLQLaw`); the controller then skips the force mapping.
    plans_resistance: bool = False
    #: True for a law that reads more of the sample than the estimate (a preview channel, say):
    #: the controller hands it every sample with :meth:`observe` before asking it for the
    #: cycle's force or resistance (also on a fail-safe cycle, so its state stays current).
    observes_sample: bool = False

    def observe(self, sample: Any) -> None:  # noqa: B027 (a hook, for observes_sample laws)
        """Take this cycle's :class:`hal.base.Sample` (only when :attr:`observes_sample`)."""

    def reset(self) -> None:  # noqa: B027 (a hook: stateless laws have nothing to forget)
        """Forget any internal state (a law with a filter, e.g. LQ, clears it). The controller
        calls it when it resets and when the law is swapped in. Stateless laws: nothing."""

    @abc.abstractmethod
    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        """Desired force u on the seat, N, from h (m), zs' (m/s) and h' (m/s)."""

    @abc.abstractmethod
    def spec(self) -> str:
        """The command-line form that :func:`~regenctl.runtime.control.laws.parse_controller`
        turns back into this law."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec()!r})"

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.spec() == self.spec()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.spec()))


def finite(value: float, what: str) -> float:
    """``value`` as a float; ValueError naming ``what`` when it is NaN or infinite."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")
    return value


@dataclass(frozen=True)
class SpecKey:
    """One number of a law's command-line form.

    Attributes:
        key: its name in the form (``k1``, ``q``); positional forms give the numbers in the
            order of :attr:`LawKind.keys`, keyed forms as ``key=value``.
        field: the parameter (a field of :attr:`LawKind.params`) it sets.
        index: the element of a tuple parameter it sets (``gains[0]``), None for a scalar.
    """

    key: str
    field: str
    index: int | None = None


#: How a law is built: ``(params, model, period_s) -> Law``, or ``"module:attribute"`` naming
#: one (imported on the first build: a law with heavy dependencies keeps them off the config's
#: import path).
Builder = Callable[[Any, "SeatModel", float], Law] | str


#: The planners' compiled trajectory cost (:mod:`regenctl.runtime.control.planner`), used by
#: the ``plan`` and ``preview`` laws.
PLANNER_KERNEL = "regenctl.runtime.control._planner"


@dataclass(frozen=True)
class LawKind:
    """Everything the program knows about one law (module docstring).

    Attributes:
        name: the law's name: ``control.law``'s value and the command-line form's prefix.
        doc: one line saying what the law does (``control.law``'s description).
        forms: the command-line forms, for help texts and errors (``hinf:<k1>,<k2>``).
        params: frozen dataclass of the law's parameters (:func:`hal.params.param` fields);
            its defaults are what the bare form (``hinf``) means.
        build: how the law is built from its parameters (:data:`Builder`).
        keys: the numbers of the command-line form and the parameters they set.
        positional: True for ``name:v1,v2`` (every key, in order), False for
            ``name:key=value,...`` (any subset, any order).
        bare: whether the name alone is a form (its parameters' defaults); ``fixed`` needs its
            resistance.
        section: where the parameters live in the config: ``""`` flat in ``control``
            (``control.gains``), else ``control.<section>`` (``control.lq``). Laws may share a
            section (``lq`` and ``plan``), with the same ``params`` class.
        space: ``regenctl tune``'s default box, spec key -> (lo, hi, log scale).
        tune_keys: the spec keys ``regenctl tune`` may search or hold (default: every key).
        check: ``check(params, model)`` raises ValueError (``<field>: <what>``) when the
            parameters do not fit the controller's seat model; run for the config and for a
            command-line form alike.
        compiled: the compiled module the law's implementation uses where it is built (and
            runs slower without: numpy); the config warns where it is not importable.
    """

    name: str
    doc: str
    forms: tuple[str, ...]
    params: type
    build: Builder
    keys: tuple[SpecKey, ...]
    positional: bool = True
    bare: bool = True
    section: str = ""
    space: Mapping[str, tuple[float, float, bool]] = field(default_factory=dict)
    tune_keys: tuple[str, ...] = ()
    check: Callable[[Any, SeatModel], None] | None = None
    compiled: str = ""

    def __post_init__(self) -> None:
        fields = {f.name for f in dataclasses.fields(self.params)}
        for k in self.keys:
            if k.field not in fields:
                raise ValueError(f"law {self.name!r}: key {k.key!r} sets no field of {self.params}")
        for k in (*self.space, *self.tune_keys):
            if k not in self.key_names:
                raise ValueError(f"law {self.name!r}: {k!r} is not one of its keys")

    # -- the parts of a spec ---------------------------------------------------------------
    @property
    def key_names(self) -> tuple[str, ...]:
        """The spec keys, in declaration order."""
        return tuple(k.key for k in self.keys)

    @property
    def tunable(self) -> tuple[str, ...]:
        """The spec keys ``regenctl tune`` may search or hold."""
        return self.tune_keys or self.key_names

    def is_integer(self, key: str) -> bool:
        """True when spec key ``key`` sets a whole-number parameter."""
        spec = self._key(key)
        tp = _hints(self.params)[spec.field]
        if spec.index is not None:
            tp = typing.get_args(tp)[spec.index]
        return tp is int

    def _key(self, key: str) -> SpecKey:
        for k in self.keys:
            if k.key == key:
                return k
        raise ValueError(f"{self.name} has no parameter {key!r}; it has {list(self.key_names)}")

    def parse_args(self, args: str | None) -> dict[str, float]:
        """The numbers of a spec's part after the colon (None: the bare name), by spec key.

        Raises:
            ValueError: a missing, repeated or unknown key, a count that does not match, or
                anything that is not a finite number (whole where the parameter is).
        """
        if args is None:
            if not self.bare:
                raise ValueError(f"{self.name} needs its parameters")
            return {}
        parts = [p.strip() for p in args.split(",")]
        if self.positional:
            if len(parts) != len(self.keys) or not all(parts):
                raise ValueError(f"{self.name} takes {len(self.keys)} numbers")
            return {k.key: self._number(k.key, p) for k, p in zip(self.keys, parts, strict=True)}
        values: dict[str, float] = {}
        for part in parts:
            key, eq, val = part.partition("=")
            key = key.strip().lower()
            if not part or not eq or key not in self.key_names:
                raise ValueError(
                    f"{self.name} parameter {part!r}: expected key=value, key one of "
                    f"{list(self.key_names)}"
                )
            if key in values:
                raise ValueError(f"{self.name} parameter {key!r} given twice")
            values[key] = self._number(key, val.strip())
        return values

    def _number(self, key: str, text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise ValueError(f"{self.name} parameter {key!r}: {text!r} is not a number") from None
        if not math.isfinite(x):
            raise ValueError(f"{self.name} parameter {key!r}: numbers must be finite")
        if self.is_integer(key):
            if x != int(x):
                raise ValueError(f"{self.name} parameter {key!r}: {text!r} is not a whole number")
            return int(x)
        return x

    def with_values(self, values: Mapping[str, float], base: Any = None) -> Any:
        """The parameters with the spec keys' ``values`` set over ``base`` (default: the
        defaults); whole-number parameters rounded. Runs the parameters' own checks
        (``__post_init__``: ValueError; the laws that call :func:`hal.params.check_numbers`
        there also check their declared bounds)."""
        params = self.params() if base is None else base
        changes: dict[str, Any] = {}
        for key, value in values.items():
            k = self._key(key)
            v = round(value) if self.is_integer(key) else float(value)
            if k.index is None:
                changes[k.field] = v
            else:
                items = list(changes.get(k.field, getattr(params, k.field)))
                items[k.index] = v
                changes[k.field] = tuple(items)
        return dataclasses.replace(params, **changes) if changes else params

    def values(self, params: Any) -> dict[str, float]:
        """The spec keys' values in ``params`` (the inverse of :meth:`with_values`)."""
        out = {}
        for k in self.keys:
            v = getattr(params, k.field)
            out[k.key] = v if k.index is None else v[k.index]
        return out

    def spec(self, values: Mapping[str, float]) -> str:
        """The command-line form with ``values`` (spec key -> number): every key for a
        positional form, the keys given (in declaration order) for a keyed one."""
        unknown = [k for k in values if k not in self.key_names]
        if unknown:
            self._key(unknown[0])
        num = {k: (round(v) if self.is_integer(k) else float(v)) for k, v in values.items()}
        if self.positional:
            missing = [k for k in self.key_names if k not in num]
            if missing:
                raise ValueError(f"{self.name} needs {list(self.key_names)}, missing {missing}")
            return f"{self.name}:" + ",".join(repr(num[k]) for k in self.key_names)
        given = [k for k in self.key_names if k in num]
        if not given:
            return self.name
        return f"{self.name}:" + ",".join(f"{k}={num[k]!r}" for k in given)

    # -- the config --------------------------------------------------------------------------
    @property
    def prefix(self) -> str:
        """The dotted config key the parameters live under (``control``, ``control.lq``)."""
        return f"control.{self.section}" if self.section else "control"

    def config_keys(self, values: Mapping[str, float], base: Any = None) -> dict[str, Any]:
        """The dotted config keys (and values) that ``values`` set, ``control.law`` first
        (a tuple parameter whole: ``control.gains: [k1, k2]``; the others from ``base``)."""
        params = self.with_values(values, base)
        out: dict[str, Any] = {"control.law": self.name}
        for k in self.keys:
            if k.key in values:
                v = getattr(params, k.field)
                out[f"{self.prefix}.{k.field}"] = list(v) if isinstance(v, tuple) else v
        return out

    def params_of(self, control: Any) -> Any:
        """This law's parameters in a :class:`~regenctl.runtime.config.ControlConfig`."""
        if self.section:
            return getattr(control, self.section)
        names = [f.name for f in dataclasses.fields(self.params)]
        return self.params(**{n: getattr(control, n) for n in names})

    # -- building ------------------------------------------------------------------------------
    def make(self, params: Any, model: SeatModel, period_s: float) -> Law:
        """The law with ``params`` for ``model`` at ``period_s`` (:attr:`build`)."""
        build = self.build
        if isinstance(build, str):
            module, _, attr = build.partition(":")
            build = getattr(importlib.import_module(module), attr)
        return build(params, model, period_s)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def hints(cls: type) -> dict[str, Any]:
    """Resolved type annotations of a parameter dataclass (cached)."""
    return _hints(cls)
