"""Control laws: what force (or resistance) the seat should get from its state.

Every law sees the estimated state x1 = h = zs - zv (m), x2 = zs' (seat absolute velocity, m/s)
and h' (m/s). A force law returns the desired force u (N) on the seat mass, which the mapping of
Eq. 21-24 turns into a resistance; :class:`FixedResistanceLaw` names a resistance directly and
bypasses the mapping. Laws are small immutable objects, so swapping one in at a cycle boundary is
a single assignment.

Command-line forms (:func:`parse_controller`): ``hinf``, ``hinf:k1,k2``, ``skyhook``,
``skyhook:<c N s/m>``, ``fixed:<Ohm>``, ``lq``, ``lq:q=<1/s^4>,rho=<->,energy=<0..1>,harvest=<Ohm>``
(the Wk-shaped clipped-optimal LQ law of :mod:`regenctl.runtime.control.lq`; any subset of its
keys).
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from regenctl.runtime.control.model import SeatModel

#: The paper's H-infinity gain K = [4600, -600] (Eq. 18, Section 4.1): N/m and N s/m.
PAPER_GAINS: tuple[float, float] = (4600.0, -600.0)
#: Default skyhook coefficient, N s/m. It is about twice the generator's hardest damping
#: (dc(0) = 689 N s/m, Eq. 12), so large demands saturate at r_min (Eq. 23) and the law behaves
#: close to on-off skyhook; a baseline, not a tuned design.
DEFAULT_SKYHOOK_NS_M: float = 1500.0

_FORMS = (
    "expected one of: 'hinf', 'hinf:<k1>,<k2>', 'skyhook', 'skyhook:<c N s/m>', 'fixed:<Ohm>', "
    "'lq', 'lq:q=<1/s^4>,rho=<weight>,energy=<0..1>,harvest=<Ohm>'"
)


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

    def reset(self) -> None:  # noqa: B027 (a hook: stateless laws have nothing to forget)
        """Forget any internal state (a law with a filter, e.g. LQ, clears it). The controller
        calls it when it resets and when the law is swapped in. Stateless laws: nothing."""

    @abc.abstractmethod
    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        """Desired force u on the seat, N, from h (m), zs' (m/s) and h' (m/s)."""

    @abc.abstractmethod
    def spec(self) -> str:
        """The command-line form that :func:`parse_controller` turns back into this law."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec()!r})"

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.spec() == self.spec()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.spec()))


def _finite(value: float, what: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")
    return value


class HInfinityLaw(Law):
    """State feedback u = K X = k1 x1 + k2 x2 (Eq. 18), x1 = zs - zv, x2 = zs'.

    Args:
        gains: (k1 N/m, k2 N s/m); the paper's design (Eq. 20) gives K = [4600, -600].
    """

    __slots__ = ("k1", "k2")

    def __init__(self, gains: tuple[float, float] = PAPER_GAINS) -> None:
        if len(gains) != 2:
            raise ValueError(f"HInfinityLaw needs two gains (k1, k2), got {gains!r}")
        object.__setattr__(self, "k1", _finite(gains[0], "k1"))
        object.__setattr__(self, "k2", _finite(gains[1], "k2"))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    @property
    def gains(self) -> tuple[float, float]:
        """(k1, k2) in N/m and N s/m."""
        return (self.k1, self.k2)

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        return self.k1 * x1_m + self.k2 * x2_mps

    def spec(self) -> str:
        return f"hinf:{self.k1!r},{self.k2!r}"


class SkyhookLaw(Law):
    """Ideal skyhook damping u = -c_sky zs' (a baseline; the mapping clips it to what the
    semi-active device can give, Eq. 23).

    Args:
        c_sky_ns_m: skyhook coefficient, N s/m (>= 0); default :data:`DEFAULT_SKYHOOK_NS_M`.
    """

    __slots__ = ("c_sky_ns_m",)

    def __init__(self, c_sky_ns_m: float = DEFAULT_SKYHOOK_NS_M) -> None:
        c = _finite(c_sky_ns_m, "c_sky_ns_m")
        if c < 0.0:
            raise ValueError(f"c_sky_ns_m must be >= 0, got {c}")
        object.__setattr__(self, "c_sky_ns_m", c)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        return -self.c_sky_ns_m * x2_mps

    def spec(self) -> str:
        return f"skyhook:{self.c_sky_ns_m!r}"


class FixedResistanceLaw(Law):
    """A constant external resistance (passive baseline: 0 Ohm hardest, 50 Ohm softest).

    Bypasses the force mapping; the controller still clamps it to the model's [r_min, r_max].

    Args:
        re_ohm: the resistance, Ohm (>= 0).
    """

    __slots__ = ("fixed_re_ohm",)

    def __init__(self, re_ohm: float) -> None:
        re = _finite(re_ohm, "re_ohm")
        if re < 0.0:
            raise ValueError(f"re_ohm must be >= 0, got {re}")
        object.__setattr__(self, "fixed_re_ohm", re)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        """Not a force law: the controller uses ``fixed_re_ohm`` instead."""
        raise TypeError("FixedResistanceLaw has no force; use fixed_re_ohm")

    def spec(self) -> str:
        return f"fixed:{self.fixed_re_ohm!r}"


def _numbers(text: str, args: str, count: int) -> list[float]:
    parts = [p.strip() for p in args.split(",")]
    if len(parts) != count or not all(parts):
        raise ValueError(f"bad controller {text!r}: {_FORMS}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"bad controller {text!r}: not a number; {_FORMS}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"bad controller {text!r}: numbers must be finite; {_FORMS}")
    return values


def parse_controller(text: str, model: SeatModel | None = None, period_s: float = 0.01) -> Law:
    """Parse a command-line controller form into a :class:`Law`.

    Forms: ``hinf`` (the paper's K = [4600, -600]), ``hinf:k1,k2``, ``skyhook`` (c =
    :data:`DEFAULT_SKYHOOK_NS_M`), ``skyhook:<c N s/m>``, ``fixed:<Ohm>``, ``lq`` and
    ``lq:q=..,rho=..,energy=..,harvest=..`` (:mod:`regenctl.runtime.control.lq`). Case and
    surrounding spaces are ignored. ``model`` (default Table 2) and ``period_s`` (s) are what a
    model-based law (LQ) is designed for; the other laws ignore them.

    Raises:
        ValueError: naming the expected forms, on anything else.
    """
    raw = text.strip()
    name, sep, args = raw.partition(":")
    name = name.strip().lower()
    try:
        if name == "hinf":
            if not sep:
                return HInfinityLaw()
            k1, k2 = _numbers(text, args, 2)
            return HInfinityLaw((k1, k2))
        if name == "skyhook":
            if not sep:
                return SkyhookLaw()
            (c,) = _numbers(text, args, 1)
            return SkyhookLaw(c)
        if name == "fixed" and sep:
            (re,) = _numbers(text, args, 1)
            return FixedResistanceLaw(re)
        if name in ("lq", "plan"):
            from regenctl.runtime.control.lq import LQLaw, LQParams, PlannedLQLaw, parse_lq_params

            params = parse_lq_params(args) if sep else LQParams()
            cls = LQLaw if name == "lq" else PlannedLQLaw
            return cls(params, model, period_s)
    except ValueError as exc:
        if str(exc).startswith("bad controller"):
            raise
        raise ValueError(f"bad controller {text!r}: {exc}; {_FORMS}") from None
    raise ValueError(f"bad controller {text!r}: {_FORMS}")
