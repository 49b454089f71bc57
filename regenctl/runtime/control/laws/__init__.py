"""The control laws, one module each, and the registry the rest of the program reads them from.

A law lives in one module of this package (``hinf``, ``skyhook``, ``fixed``, ``lq``): the
:class:`~regenctl.runtime.control.laws.base.Law` itself and its
:class:`~regenctl.runtime.control.laws.base.LawKind` (``LAW``, or ``LAWS`` for several): name,
command-line forms, parameters with their units, bounds and config keys, how it is built, and
``regenctl tune``'s box. Every module here is found by itself (:func:`kinds`: a listing of
this package, no scan of the installed distributions), so adding a law is adding a module (and
its tests); a law kept outside the project is handed to :func:`register` before the config is
first loaded.

What reads the registry:

* the config (:mod:`regenctl.runtime.config`): ``control.law``'s choices, and each law's
  parameters as ``control`` keys (:func:`config_fields`);
* the command line: :func:`parse_controller` for ``--controller`` and :func:`help_text`;
* the composition root (:func:`regenctl.runtime.app.build_law`): :func:`from_config`,
  :func:`from_spec` (a form, checked against its config keys' bounds);
* the tuner (:mod:`regenctl.studies.tune`): each kind's space, spec and config keys.

Command-line forms (:func:`parse_controller`): ``hinf``, ``hinf:k1,k2``, ``skyhook``,
``skyhook:<c N s/m>``, ``fixed:<Ohm>``, ``lq``, ``lq:q=<1/s^4>,rho=<->,energy=<0..1>,
harvest=<Ohm>``, ``plan``, ``plan:...`` (:mod:`regenctl.runtime.control.lq`; any subset of their
keys).
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hal.params import ConfigError, check, section
from regenctl.runtime.control.laws.base import Law, LawKind, SpecKey, hints
from regenctl.runtime.control.laws.fixed import FixedResistanceLaw
from regenctl.runtime.control.laws.hinf import PAPER_GAINS, HInfinityLaw
from regenctl.runtime.control.laws.skyhook import DEFAULT_SKYHOOK_NS_M, SkyhookLaw

if TYPE_CHECKING:
    from regenctl.runtime.control.model import SeatModel

__all__ = [
    "DEFAULT_SKYHOOK_NS_M",
    "PAPER_GAINS",
    "FixedResistanceLaw",
    "HInfinityLaw",
    "Law",
    "LawKind",
    "SkyhookLaw",
    "SpecKey",
    "config_fields",
    "forms",
    "from_config",
    "from_spec",
    "help_text",
    "kind",
    "kinds",
    "names",
    "parse_controller",
    "register",
]

#: Modules of this package that declare no law.
_NOT_LAWS = frozenset({"base"})

_kinds: dict[str, LawKind] | None = None
_sealed = False


def _found() -> dict[str, LawKind]:
    """The laws of this package's modules."""
    found: dict[str, LawKind] = {}

    def add(kind: Any, where: str) -> None:
        if not isinstance(kind, LawKind):
            raise TypeError(f"{where}: expected a LawKind, got {type(kind).__name__}")
        if kind.name in found:
            raise ValueError(f"{where}: a law named {kind.name!r} is declared twice")
        found[kind.name] = kind

    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_") or info.name in _NOT_LAWS:
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        declared = getattr(module, "LAWS", None) or (getattr(module, "LAW", None),)
        for k in declared:
            if k is not None:
                add(k, module.__name__)
    return found


def kinds() -> Mapping[str, LawKind]:
    """Every known law by name, in name order."""
    global _kinds
    if _kinds is None:
        found = _found()
        _kinds = {name: found[name] for name in sorted(found)}
    return _kinds


def names() -> tuple[str, ...]:
    """The names of the known laws (``control.law``'s choices)."""
    return tuple(kinds())


def kind(name: str) -> LawKind:
    """The law named ``name``; ValueError naming the known ones otherwise."""
    found = kinds().get(name)
    if found is None:
        raise ValueError(f"unknown law {name!r}; expected one of {', '.join(names())}")
    return found


def register(new: LawKind) -> None:
    """Add a law (a test's, a plug-in's) before the config is first loaded.

    Raises:
        RuntimeError: the config's schema was already made (its keys would lack the law's).
        ValueError: a law of that name exists.
    """
    if not isinstance(new, LawKind):
        raise TypeError(f"expected a LawKind, got {type(new).__name__}")
    if _sealed:
        raise RuntimeError(
            f"law {new.name!r} registered after the config schema was made: register laws "
            "before regenctl.runtime.config is imported"
        )
    if new.name in kinds():
        raise ValueError(f"a law named {new.name!r} exists")
    global _kinds
    _kinds = {name: k for name, k in sorted({**kinds(), new.name: new}.items())}


# -- the config ------------------------------------------------------------------------------
def config_fields(
    reserved: frozenset[str] = frozenset(),
) -> tuple[list[tuple[str, Any, Any]], list[tuple[str, Any, Any]]]:
    """The laws' parameters as ``control`` keys, for ``dataclasses.make_dataclass``: (flat keys,
    sections), each a list of ``(name, type, field)``. Seals the registry (:func:`register`).

    Raises:
        ValueError: two laws declare the same key, one section with different classes, or a
            key in ``reserved`` (the controller's own keys: ``law``, ``fail_safe_ohm``, ...).
    """
    global _sealed
    _sealed = True
    flat: dict[str, tuple[str, Any, Any]] = {}
    sections: dict[str, tuple[str, Any, Any]] = {}
    owner: dict[str, str] = {}
    for k in kinds().values():
        names = [k.section] if k.section else [f.name for f in dataclasses.fields(k.params)]
        taken = [n for n in names if n in reserved]
        if taken:
            raise ValueError(
                f"law {k.name!r} declares control.{taken[0]}, a key of the controller itself"
            )
        if k.section:
            have = sections.get(k.section)
            if have is not None and have[1] is not k.params:
                raise ValueError(
                    f"laws {owner[k.section]!r} and {k.name!r}: section "
                    f"control.{k.section} declared with two classes"
                )
            doc = (k.params.__doc__ or "").strip().splitlines()[0]
            sections[k.section] = (k.section, k.params, section(k.params, doc=doc))
            owner.setdefault(k.section, k.name)
            continue
        types = hints(k.params)
        for f in dataclasses.fields(k.params):
            if f.name in flat or f.name in sections:
                raise ValueError(
                    f"laws {owner[f.name]!r} and {k.name!r} both declare control.{f.name}"
                )
            copy = dataclasses.field(
                default=f.default, default_factory=f.default_factory, metadata=f.metadata
            )
            flat[f.name] = (f.name, types[f.name], copy)
            owner[f.name] = k.name
    return list(flat.values()), list(sections.values())


def law_doc() -> str:
    """``control.law``'s description: every law with its one line."""
    return "; ".join(f"{k.name}: {k.doc}" for k in kinds().values())


def check_config(control: Any) -> None:
    """Every law's cross-check against the controller's model (``control.model``), for a
    :class:`~regenctl.runtime.config.ControlConfig` being made (ValueError ``<field>: ...``)."""
    for k in kinds().values():
        if k.check is not None:
            k.check(k.params_of(control), control.model)


def from_config(control: Any, period_s: float) -> Law:
    """The law ``control.law`` names, with its parameters from ``control``."""
    k = kind(control.law)
    return k.make(k.params_of(control), control.model, period_s)


# -- the command line --------------------------------------------------------------------------
def forms() -> str:
    """Every command-line form, for error messages: ``expected one of: 'hinf', ...``."""
    return "expected one of: " + ", ".join(repr(f) for k in kinds().values() for f in k.forms)


def help_text() -> str:
    """The ``--controller`` help: every form."""
    return " | ".join(f for k in kinds().values() for f in k.forms)


def parse_spec(text: str) -> tuple[LawKind, Any]:
    """A command-line form -> (its law, its parameters). Case and surrounding spaces are
    ignored. The parameters passed their own checks, not yet their config bounds.

    Raises:
        ValueError: ``bad controller '<text>': <what>; expected one of: <forms>``.
    """
    name, sep, args = text.strip().partition(":")
    name = name.strip().lower()
    found = kinds().get(name)
    if found is None:
        raise ValueError(f"bad controller {text!r}: {forms()}")
    try:
        values = found.parse_args(args if sep else None)
        return found, found.with_values(values)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"bad controller {text!r}: {exc}; {forms()}") from None


def parse_controller(text: str, model: SeatModel | None = None, period_s: float = 0.01) -> Law:
    """Parse a command-line controller form into a :class:`Law`.

    ``model`` (default Table 2) and ``period_s`` (s) are what a model-based law (LQ) is designed
    for; the other laws ignore them. Config bounds are not checked here (:func:`from_spec`).

    Raises:
        ValueError: naming the expected forms, on anything else.
    """
    k, params = parse_spec(text)
    return _make(text, k, params, model, period_s)


def _make(text: str, k: LawKind, params: Any, model: SeatModel | None, period_s: float) -> Law:
    if model is None:
        from regenctl.runtime.control.model import SeatModel

        model = SeatModel()
    try:
        return k.make(params, model, period_s)
    except ValueError as exc:
        raise ValueError(f"bad controller {text!r}: {exc}; {forms()}") from None


def from_spec(text: str, model: SeatModel, period_s: float) -> Law:
    """:func:`parse_controller`, with the parameters checked as the config checks its keys:
    against the model (:attr:`LawKind.check`) and against the keys' bounds.

    Raises:
        ValueError: ``bad controller ...`` (the form), or ``'<spec>': <key>: <what>``.
    """
    k, params = parse_spec(text)
    try:
        if k.check is not None:
            k.check(params, model)
        check(params, k.prefix)
    except ConfigError as exc:
        raise ValueError(f"{text!r}: {exc.key}: {exc.message}") from None
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{text!r}: {exc}") from None
    return _make(text, k, params, model, period_s)
