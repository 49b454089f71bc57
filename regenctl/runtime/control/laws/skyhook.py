"""Ideal skyhook damping u = -c zs': a baseline law.

Config: ``control.skyhook_c_ns_m``; command line: ``skyhook`` (c = 1500 N s/m) or
``skyhook:<c N s/m>``; ``regenctl tune --law skyhook`` searches c.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.params import param
from regenctl.runtime.control.laws.base import Law, LawKind, SpecKey, finite

#: Default skyhook coefficient, N s/m. It is about twice the generator's hardest damping
#: (dc(0) = 689 N s/m, Eq. 12), so large demands saturate at r_min (Eq. 23) and the law behaves
#: close to on-off skyhook; a baseline, not a tuned design.
DEFAULT_SKYHOOK_NS_M: float = 1500.0


@dataclass(frozen=True)
class SkyhookParams:
    """The skyhook law's coefficient (flat in ``control``)."""

    skyhook_c_ns_m: float = param(
        DEFAULT_SKYHOOK_NS_M,
        unit="N s/m",
        lo=0.0,
        hi=1e5,
        live=True,
        doc="skyhook damping of u = -c zs'",
    )


class SkyhookLaw(Law):
    """Ideal skyhook damping u = -c_sky zs' (a baseline; the mapping clips it to what the
    semi-active device can give, Eq. 23).

    Args:
        c_sky_ns_m: skyhook coefficient, N s/m (>= 0); default :data:`DEFAULT_SKYHOOK_NS_M`.
    """

    __slots__ = ("c_sky_ns_m",)

    def __init__(self, c_sky_ns_m: float = DEFAULT_SKYHOOK_NS_M) -> None:
        c = finite(c_sky_ns_m, "c_sky_ns_m")
        if c < 0.0:
            raise ValueError(f"c_sky_ns_m must be >= 0, got {c}")
        object.__setattr__(self, "c_sky_ns_m", c)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        return -self.c_sky_ns_m * x2_mps

    def spec(self) -> str:
        return f"skyhook:{self.c_sky_ns_m!r}"


def _build(params: SkyhookParams, model: Any, period_s: float) -> SkyhookLaw:
    return SkyhookLaw(params.skyhook_c_ns_m)


LAW = LawKind(
    name="skyhook",
    doc="u = -c zs'",
    forms=("skyhook", "skyhook:<c N s/m>"),
    params=SkyhookParams,
    build=_build,
    keys=(SpecKey("c", "skyhook_c_ns_m"),),
    space={"c": (0.0, 5000.0, False)},
)
