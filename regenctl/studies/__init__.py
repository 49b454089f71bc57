"""What runs on an engineer's desk: ride-comfort evaluation, the comfort bound, controller design
and identification, parameter tuning and the fault campaign.

Built on :mod:`regenctl.runtime` (the same loop evaluates what the vehicle runs); the runtime never
imports these.
"""
