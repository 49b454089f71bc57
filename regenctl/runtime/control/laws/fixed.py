"""A constant external resistance: the passive baselines (0 Ohm hardest, 50 Ohm softest).

Config: ``control.fixed_ohm``; command line: ``fixed:<Ohm>``; ``regenctl tune --law fixed``
searches the resistance (``evaluate``'s ``best-fixed`` does it by a bounded search).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.params import param
from regenctl.runtime.control.laws.base import Law, LawKind, SpecKey, finite


@dataclass(frozen=True)
class FixedParams:
    """The fixed law's resistance (flat in ``control``)."""

    fixed_ohm: float = param(
        50.0, unit="Ohm", lo=0.0, hi=50.0, live=True, doc="resistance of the fixed law"
    )


class FixedResistanceLaw(Law):
    """A constant external resistance (passive baseline: 0 Ohm hardest, 50 Ohm softest).

    Bypasses the force mapping; the controller still clamps it to the model's [r_min, r_max].

    Args:
        re_ohm: the resistance, Ohm (>= 0).
    """

    __slots__ = ("fixed_re_ohm",)

    def __init__(self, re_ohm: float) -> None:
        re = finite(re_ohm, "re_ohm")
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


def _build(params: FixedParams, model: Any, period_s: float) -> FixedResistanceLaw:
    return FixedResistanceLaw(params.fixed_ohm)


def _check(params: FixedParams, model: Any) -> None:
    """The resistance lies in the controller model's [r_min, r_max]."""
    r, lo, hi = params.fixed_ohm, model.r_min, model.r_max
    if not lo <= r <= hi:
        raise ValueError(
            f"fixed_ohm: {r:g} Ohm is outside the rheostat's range [{lo:g}, {hi:g}] Ohm "
            "(control.model.r_min / r_max)"
        )


LAW = LawKind(
    name="fixed",
    doc="constant resistance",
    forms=("fixed:<Ohm>",),
    params=FixedParams,
    build=_build,
    keys=(SpecKey("ohm", "fixed_ohm"),),
    bare=False,
    space={"ohm": (0.0, 50.0, False)},
    check=_check,
)
