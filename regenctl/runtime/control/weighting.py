"""The ISO 2631-1 frequency weightings' Annex A parameters (Wk vertical, Wd horizontal).

One definition for both sides of the tree: the LQ law shapes its cost with Wk
(:func:`regenctl.runtime.control.lq.wk_velocity_filter`), and the evaluation filters measured
accelerations with it (:mod:`regenctl.studies.evaluation.iso2631`). Plain numbers, no scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class Weighting:
    """Annex A parameters of one frequency weighting (frequencies in Hz, Q dimensionless).

    ``f5``/``f6`` set to None mean "no upward step" (Hs = 1), as for Wd.
    """

    name: str
    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float | None = None
    q5: float = 1.0
    f6: float | None = None
    q6: float = 1.0
    k: float = 1.0
    q1: float = 1.0 / _SQRT2
    q2: float = 1.0 / _SQRT2

    def slowest_decay_rate(self) -> float:
        """Smallest |Re(pole)| of the weighting (1/s); sets the FFT zero-padding length."""
        rates = [2 * math.pi * self.f1 / (2 * self.q1), 2 * math.pi * self.f4 / (2 * self.q4)]
        if self.f6 is not None:
            rates.append(2 * math.pi * self.f6 / (2 * self.q6))
        return min(rates)


#: Weightings by name: Wk (vertical, seated/standing/recumbent) and Wd (horizontal).
WEIGHTINGS: dict[str, Weighting] = {
    "Wk": Weighting(
        "Wk", f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91
    ),
    "Wd": Weighting("Wd", f1=0.4, f2=100.0, f3=2.0, f4=2.0, q4=0.63),
}


def get_weighting(name: str) -> Weighting:
    """The :class:`Weighting` called ``name`` ("Wk" or "Wd", case-insensitive)."""
    for key, w in WEIGHTINGS.items():
        if key.lower() == name.lower():
            return w
    raise ValueError(f"unknown frequency weighting {name!r}; expected one of {list(WEIGHTINGS)}")
