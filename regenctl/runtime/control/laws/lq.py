"""The Wk-shaped clipped-optimal LQ law (``lq``) and its rheostat planner (``plan``): declared here.

Config: the section ``control.lq`` (:class:`LQParams`, shared by both laws); command line:
``lq`` / ``plan`` (the defaults) or ``lq:q=..,rho=..,energy=..,harvest=..,lead=..`` /
``plan:q=..,rho=..,horizon=..,friction=..,tau=..`` (any subset of the keys, any order);
``regenctl tune`` searches q, rho and lead (``lq``) or q, rho, horizon and tau (``plan``).

The laws themselves (the Riccati design, the Wk filter, the planner; numpy and scipy) are in
:mod:`regenctl.runtime.control.lq`, imported when one is built: loading a config or printing
a help text does not pay for them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.params import check_numbers, param
from regenctl.runtime.control.laws.base import PLANNER_KERNEL, LawKind, SpecKey

#: Defaults of the LQ weights: deflection weight (1/s^4) and control weight (dimensionless,
#: u / m against a_w). From ``regenctl tune`` on the standard random scenario
#: (docs/evaluation.md, "Laws beyond the paper").
DEFAULT_Q_DEFL: float = 1000.0
DEFAULT_RHO: float = 0.05
#: Matched load: the generator's internal resistance Ri (Table 1), Ohm.
DEFAULT_HARVEST_OHM: float = 5.0


def q_defl_param(default: float) -> Any:
    """The deflection weight's declaration (``[q]``), shared by the LQ-cost laws' parameters."""
    return param(
        default,
        unit="1/s^4",
        lo=0.0,
        hi=1e7,
        live=True,
        doc="[q] weight on the deflection h^2 against a_w^2 (keeps the seat off its stops)",
    )


def rho_param(default: float) -> Any:
    """The control weight's declaration (``[rho]``), shared by the LQ-cost laws' parameters."""
    return param(
        default,
        unit="",
        lo=1e-9,
        hi=1e6,
        live=True,
        doc="[rho] weight on (u / m)^2 against a_w^2; larger is gentler",
    )


@dataclass(frozen=True, slots=True)
class LQParams:
    """Weights of the lq and plan laws (regenctl tune).

    ``control.lq`` in the config; the spec's keys in brackets. Declared once here, with units
    and bounds; all live (a new law at a cycle boundary)."""

    q_defl: float = q_defl_param(DEFAULT_Q_DEFL)
    rho: float = rho_param(DEFAULT_RHO)
    energy: float = param(
        0.0,
        unit="",
        lo=0.0,
        hi=1.0,
        live=True,
        doc="[energy] blend from the comfort force (0) to the harvesting resistance's (1)",
    )
    harvest_ohm: float = param(
        DEFAULT_HARVEST_OHM,
        unit="Ohm",
        lo=0.0,
        hi=1e3,
        live=True,
        doc="[harvest] resistance the energy blend pulls towards (Ri = 5 Ohm: matched load)",
    )
    lead_s: float = param(
        0.0,
        unit="s",
        lo=0.0,
        hi=0.2,
        live=True,
        doc="[lead] anticipation: the force the closed-loop model wants this far ahead",
    )
    horizon: int = param(
        12,
        unit="periods",
        lo=1,
        hi=50,
        live=True,
        doc="[horizon] planning horizon of the plan law, control periods",
    )
    friction_n: float = param(
        0.0,
        unit="N",
        lo=0.0,
        hi=1e4,
        live=True,
        doc="[friction] Coulomb friction the plan law predicts with (f_r of Eq. 8, 14)",
    )
    floor_tau_s: float = param(
        0.2,
        unit="s",
        lo=0.0,
        hi=10.0,
        live=True,
        doc="[tau] the plan law's floor velocity decays with this time constant; 0 holds it",
    )

    def __post_init__(self) -> None:
        check_numbers(self)  # finite, whole where an int, inside the declared bounds


#: The spec keys of both forms and the :class:`LQParams` field each sets.
_KEYS = (
    SpecKey("q", "q_defl"),
    SpecKey("rho", "rho"),
    SpecKey("energy", "energy"),
    SpecKey("harvest", "harvest_ohm"),
    SpecKey("lead", "lead_s"),
    SpecKey("horizon", "horizon"),
    SpecKey("friction", "friction_n"),
    SpecKey("tau", "floor_tau_s"),
)

LQ = LawKind(
    name="lq",
    doc="clipped-optimal LQ on a Wk-shaped cost",
    forms=("lq", "lq:q=<1/s^4>,rho=<weight>,energy=<0..1>,harvest=<Ohm>,lead=<s>"),
    params=LQParams,
    build="regenctl.runtime.control.lq:LQLaw",
    keys=_KEYS,
    positional=False,
    section="lq",
    space={"q": (10.0, 1e5, True), "rho": (1e-3, 10.0, True), "lead": (0.0, 0.04, False)},
    tune_keys=("q", "rho", "energy", "harvest", "lead"),
)

PLAN = LawKind(
    name="plan",
    doc="LQ cost, rheostat planned under its rate limit (control.lq)",
    forms=("plan", "plan:q=..,rho=..,horizon=<periods>,friction=<N>,tau=<s>"),
    params=LQParams,
    build="regenctl.runtime.control.lq:PlannedLQLaw",
    keys=_KEYS,
    positional=False,
    section="lq",
    space={
        "q": (100.0, 1e4, True),
        "rho": (1e-2, 10.0, True),
        "horizon": (6.0, 20.0, False),
        "tau": (0.0, 0.3, False),
    },
    tune_keys=("q", "rho", "horizon", "friction", "tau"),
    compiled=PLANNER_KERNEL,
)

LAWS = (LQ, PLAN)
