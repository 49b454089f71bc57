"""The simplified seat model used for control (Ning et al. 2018, Eq. 11-16, Table 2).

The seat is a mass on a spring and a damper whose stiffness and damping depend on the external
resistance Re of the regenerative generator:

- (11) k(Re) = k0 + ak / (bk + Re) + ck = k0 + dk(Re)
- (12) c(Re) = c0 + ac / (bc + Re) + cc = c0 + dc(Re)

The controllable part of the suspension force is the generator's share, u = -dk(Re) h - dc(Re) h'
(the right side of Eq. 24), with h = zs - zv the deflection. The state-space form of Eq. 15-16,
with X = [zs - zv, zs'], w = [zv', Fd], serves the H-infinity design (Eq. 17-20).

Sign convention: h = zs - zv (seat minus floor, up positive), u acts on the seat mass (Eq. 13).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from hal.params import param

if TYPE_CHECKING:
    import numpy as np


class StateSpace(NamedTuple):
    """Matrices of Eq. 15-16: X' = A X + B1 w + B2 u, Z = C1 X + D11 w + D12 u.

    X = [zs - zv, zs'] (m, m/s), w = [zv', Fd] (m/s, N), u in N,
    Z = [alpha (zs - zv), zs''].
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray


@dataclass(frozen=True, slots=True)
class SeatModel:
    """Parameters of the simplified model, Table 2 of the paper (80 kg load).

    ``r_min`` and ``r_max`` bound the external resistance the rheostat can give; the fitted
    curves of Eq. 11-12 are only meaningful inside the identified 0-50 Ohm range.
    """

    mass_kg: float = param(
        80.0, unit="kg", doc="sprung mass on the seat (Eq. 13)", lo=1.0, hi=500.0
    )
    k0: float = param(4500.0, unit="N/m", doc="base stiffness k0 (Eq. 11, Table 2)", lo=0.0, hi=1e6)
    c0: float = param(136.16, unit="N s/m", doc="base damping c0 (Eq. 12, Table 2)", lo=0.0, hi=1e5)
    ak: float = param(
        3592.0, unit="N Ohm/m", doc="stiffness term ak (Eq. 11, Table 2)", lo=0.0, hi=1e7
    )
    bk: float = param(2.345, unit="Ohm", doc="stiffness pole bk (Eq. 11, Table 2)", lo=1e-6, hi=1e4)
    ck: float = param(
        -99.94, unit="N/m", doc="stiffness offset ck (Eq. 11, Table 2)", lo=-1e5, hi=1e5
    )
    ac: float = param(
        4065.0, unit="N s Ohm/m", doc="damping term ac (Eq. 12, Table 2)", lo=0.0, hi=1e7
    )
    bc: float = param(5.292, unit="Ohm", doc="damping pole bc (Eq. 12, Table 2)", lo=1e-6, hi=1e4)
    cc: float = param(
        -78.73, unit="N s/m", doc="damping offset cc (Eq. 12, Table 2)", lo=-1e5, hi=1e5
    )
    r_min: float = param(
        0.0, unit="Ohm", doc="lowest external resistance (hardest state)", lo=0.0, hi=1e3
    )
    r_max: float = param(
        50.0, unit="Ohm", doc="highest external resistance (softest state)", lo=0.0, hi=1e3
    )

    def __post_init__(self) -> None:
        values = (
            self.mass_kg,
            self.k0,
            self.c0,
            self.ak,
            self.bk,
            self.ck,
            self.ac,
            self.bc,
            self.cc,
            self.r_min,
            self.r_max,
        )
        if not all(math.isfinite(v) for v in values):
            raise ValueError("SeatModel: every parameter must be finite")
        if self.mass_kg <= 0.0:
            raise ValueError(f"SeatModel: mass_kg must be > 0, got {self.mass_kg}")
        if self.bk <= 0.0 or self.bc <= 0.0:
            raise ValueError(f"SeatModel: bk and bc must be > 0, got {self.bk}, {self.bc}")
        if not 0.0 <= self.r_min < self.r_max:
            raise ValueError(
                f"SeatModel: need 0 <= r_min < r_max, got r_min={self.r_min}, r_max={self.r_max}"
            )

    def dk(self, re_ohm: float) -> float:
        """Resistance-dependent stiffness dk(Re) = ak / (bk + Re) + ck, N/m (Eq. 11)."""
        return self.ak / (self.bk + re_ohm) + self.ck

    def dc(self, re_ohm: float) -> float:
        """Resistance-dependent damping dc(Re) = ac / (bc + Re) + cc, N s/m (Eq. 12)."""
        return self.ac / (self.bc + re_ohm) + self.cc

    def stiffness(self, re_ohm: float) -> float:
        """Total stiffness k(Re) = k0 + dk(Re), N/m (Eq. 11)."""
        return self.k0 + self.dk(re_ohm)

    def damping(self, re_ohm: float) -> float:
        """Total damping c(Re) = c0 + dc(Re), N s/m (Eq. 12)."""
        return self.c0 + self.dc(re_ohm)

    def state_space(self, alpha: float) -> StateSpace:
        """The matrices of Eq. 15-16 for the deflection weight ``alpha`` (> 0, 1/s^2 scale).

        Z = [alpha (zs - zv), zs''] weighs deflection against seat acceleration.
        """
        import numpy as np

        if not alpha > 0.0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        m, k0, c0 = self.mass_kg, self.k0, self.c0
        a = np.array([[0.0, 1.0], [-k0 / m, -c0 / m]])
        b1 = np.array([[-1.0, 0.0], [c0 / m, -1.0 / m]])
        b2 = np.array([[0.0], [1.0 / m]])
        c1 = np.array([[alpha, 0.0], [-k0 / m, -c0 / m]])
        d11 = np.array([[0.0, 0.0], [c0 / m, -1.0 / m]])
        d12 = np.array([[0.0], [1.0 / m]])
        return StateSpace(a, b1, b2, c1, d11, d12)
