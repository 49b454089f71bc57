"""Ride-comfort evaluation on plain numpy arrays (simulation output or recorded telemetry).

* :mod:`.iso2631`: ISO 2631-1 Wk/Wd weightings, a_w (FW-RMS), MTVV, VDV, crest factor, the
  SEAT and VDV ratios, and :func:`ride_metrics` with every Table 3 figure (paper Eq. 25).
* :mod:`.transmissibility`: seat/floor transmissibility from random excitation (H1 and
  coherence) and from sine dwells.
* :mod:`.plots`: comparison PNGs per controller (imports matplotlib only when drawing).

Nothing here imports the rest of regenctl.
"""

from regenctl.evaluation.iso2631 import (
    CREST_FACTOR_LIMIT,
    CrestFactorWarning,
    a_w,
    crest_factor,
    mtvv,
    ride_metrics,
    rms,
    running_rms,
    seat_ratio,
    vdv,
    vdv_ratio,
    weight,
    weighting_gain,
    weighting_response,
    weighting_sos,
)
from regenctl.evaluation.transmissibility import (
    TransmissibilityEstimate,
    dwell_sweep,
    dwell_transmissibility,
    h1_transmissibility,
    sine_component,
)

__all__ = [
    "CREST_FACTOR_LIMIT",
    "CrestFactorWarning",
    "TransmissibilityEstimate",
    "a_w",
    "crest_factor",
    "dwell_sweep",
    "dwell_transmissibility",
    "h1_transmissibility",
    "mtvv",
    "ride_metrics",
    "rms",
    "running_rms",
    "seat_ratio",
    "sine_component",
    "vdv",
    "vdv_ratio",
    "weight",
    "weighting_gain",
    "weighting_response",
    "weighting_sos",
]
