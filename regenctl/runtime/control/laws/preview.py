"""The preview law (``preview``): the rheostat planned over the floor motion the vehicle reports
ahead, declared here.

Config: the section ``control.preview`` (:class:`PreviewLawParams`); command line: ``preview``
(the defaults) or ``preview:q=..,rho=..,ahead=..,preview=..,smooth=..,horizon=..,tau=..,
friction=..``
(any subset of the keys, any order); ``regenctl tune --law preview`` searches q, rho, ahead and
preview. The law reads the sample's :class:`hal.base.Preview` (it ``observes_sample``) and falls
back by itself, sample by sample, to the ``plan`` law with its ``horizon`` and ``tau`` where
the preview does not reach (none, stale, faulty, or the backend has no preview channel).

The law itself (numpy) is in :mod:`regenctl.runtime.control.preview`, imported when it is built.
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.params import check_numbers, param
from regenctl.runtime.control.laws.base import PLANNER_KERNEL, LawKind, SpecKey
from regenctl.runtime.control.laws.lq import q_defl_param, rho_param

#: The longest preview the law accepts, s: a value further ahead is ignored (and a longer
#: ``preview_s`` refused). Two seconds is 28 m of road at 50 km/h, beyond any cab or axle
#: sensor's reach, and 200 samples to keep at 100 Hz.
MAX_PREVIEW_S: float = 2.0


@dataclass(frozen=True, slots=True)
class PreviewLawParams:
    """Weights, horizons and reach of the preview law (``control.preview``; spec keys in
    brackets). All live: a new law at a cycle boundary."""

    q_defl: float = q_defl_param(850.0)
    rho: float = rho_param(0.002)
    ahead_periods: int = param(
        8,
        unit="periods",
        lo=1,
        hi=50,
        live=True,
        doc="[ahead] periods planned over what the rheostat can reach while the floor ahead is "
        "known; the preview beyond them enters the value at their end",
    )
    preview_s: float = param(
        0.4,
        unit="s",
        lo=0.01,
        hi=MAX_PREVIEW_S,
        live=True,
        doc="[preview] the furthest floor ahead the law uses, s (a longer preview is cut there)",
    )
    smooth: int = param(
        5,
        unit="values",
        lo=1,
        hi=25,
        live=True,
        doc="[smooth] the preview's values averaged with their neighbours, this many (50 ms at "
        "100 Hz: costs nothing on a clean preview, halves a noisy one's loss; 1 = as received)",
    )
    horizon: int = param(
        11,
        unit="periods",
        lo=1,
        hi=50,
        live=True,
        doc="[horizon] the plan law's horizon, where no preview is known (the fallback)",
    )
    floor_tau_s: float = param(
        0.26,
        unit="s",
        lo=0.0,
        hi=10.0,
        live=True,
        doc="[tau] the fallback's floor velocity decays with this time constant; 0 holds it",
    )
    friction_n: float = param(
        0.0,
        unit="N",
        lo=0.0,
        hi=1e4,
        live=True,
        doc="[friction] Coulomb friction the planner predicts with (f_r of Eq. 8, 14)",
    )

    def __post_init__(self) -> None:
        check_numbers(self)  # finite, whole where an int, inside the declared bounds


PREVIEW = LawKind(
    name="preview",
    doc="plan law over the floor ahead (hal preview channel); plan where none is known",
    forms=(
        "preview",
        "preview:q=..,rho=..,ahead=<periods>,preview=<s>,smooth=<values>,horizon=<periods>,"
        "tau=<s>,friction=<N>",
    ),
    params=PreviewLawParams,
    build="regenctl.runtime.control.preview:PreviewPlanLaw",
    keys=(
        SpecKey("q", "q_defl"),
        SpecKey("rho", "rho"),
        SpecKey("ahead", "ahead_periods"),
        SpecKey("preview", "preview_s"),
        SpecKey("smooth", "smooth"),
        SpecKey("horizon", "horizon"),
        SpecKey("tau", "floor_tau_s"),
        SpecKey("friction", "friction_n"),
    ),
    positional=False,
    section="preview",
    space={
        "q": (100.0, 1e4, True),
        "rho": (1e-3, 1.0, True),
        "ahead": (2.0, 12.0, False),
        "preview": (0.05, 0.4, False),
    },
    compiled=PLANNER_KERNEL,
)

LAW = PREVIEW
