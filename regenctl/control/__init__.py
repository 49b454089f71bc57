"""The controller core: seat model, state estimator, control laws and force-to-resistance mapping.

Per cycle (:class:`Controller`): estimator (h, h', zs') -> law (u = K X, Eq. 18) -> mapping
(Re from Eq. 21-24) -> rheostat angle (2 deg/Ohm) with the motor's rate limit.
"""

from regenctl.control.controller import Command, Controller
from regenctl.control.estimator import EstimatorParams, StateEstimator
from regenctl.control.laws import (
    FixedResistanceLaw,
    HInfinityLaw,
    Law,
    SkyhookLaw,
    parse_controller,
)
from regenctl.control.mapping import (
    AngleRateLimiter,
    Branch,
    MappingResult,
    angle_for_resistance,
    force_at_resistance,
    map_force,
    resistance_for_angle,
    resistance_for_force,
)
from regenctl.control.model import SeatModel, StateSpace

__all__ = [
    "AngleRateLimiter",
    "Branch",
    "Command",
    "Controller",
    "EstimatorParams",
    "FixedResistanceLaw",
    "HInfinityLaw",
    "Law",
    "MappingResult",
    "SeatModel",
    "SkyhookLaw",
    "StateEstimator",
    "StateSpace",
    "angle_for_resistance",
    "force_at_resistance",
    "map_force",
    "parse_controller",
    "resistance_for_angle",
    "resistance_for_force",
]
