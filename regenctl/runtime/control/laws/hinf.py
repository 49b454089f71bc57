"""The paper's law: state feedback u = K X (Eq. 18), with K from the H-infinity design (Eq. 20).

Config: ``control.gains`` (K = [k1, k2]); command line: ``hinf`` (the paper's K) or
``hinf:<k1>,<k2>``; ``regenctl tune --law hinf`` searches k1 and k2;
``regenctl design --write`` puts a designed K into ``control.gains``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.params import param
from regenctl.runtime.control.laws.base import Law, LawKind, SpecKey, finite

#: The paper's H-infinity gain K = [4600, -600] (Eq. 18, Section 4.1): N/m and N s/m.
PAPER_GAINS: tuple[float, float] = (4600.0, -600.0)


@dataclass(frozen=True)
class HInfinityParams:
    """The H-infinity law's gains (flat in ``control``)."""

    gains: tuple[float, float] = param(
        PAPER_GAINS,
        unit="N/m, N s/m",
        lo=-1e6,
        hi=1e6,
        live=True,
        doc="K = [k1, k2] of u = k1 (zs - zv) + k2 zs' (Eq. 18); the paper's design",
    )


class HInfinityLaw(Law):
    """State feedback u = K X = k1 x1 + k2 x2 (Eq. 18), x1 = zs - zv, x2 = zs'.

    Args:
        gains: (k1 N/m, k2 N s/m); the paper's design (Eq. 20) gives K = [4600, -600].
    """

    __slots__ = ("k1", "k2")

    def __init__(self, gains: tuple[float, float] = PAPER_GAINS) -> None:
        if len(gains) != 2:
            raise ValueError(f"HInfinityLaw needs two gains (k1, k2), got {gains!r}")
        object.__setattr__(self, "k1", finite(gains[0], "k1"))
        object.__setattr__(self, "k2", finite(gains[1], "k2"))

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


def _build(params: HInfinityParams, model: Any, period_s: float) -> HInfinityLaw:
    return HInfinityLaw(params.gains)


LAW = LawKind(
    name="hinf",
    doc="u = K X (Eq. 18)",
    forms=("hinf", "hinf:<k1>,<k2>"),
    params=HInfinityParams,
    build=_build,
    keys=(SpecKey("k1", "gains", 0), SpecKey("k2", "gains", 1)),
    space={"k1": (-2000.0, 8000.0, False), "k2": (-3000.0, 0.0, False)},
)
