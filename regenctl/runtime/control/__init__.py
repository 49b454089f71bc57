"""The controller core: seat model, state estimator, control laws and force-to-resistance mapping.

Per cycle (:class:`Controller`): estimator (h, h', zs') -> law (u = K X, Eq. 18) -> mapping
(Re from Eq. 21-24) -> rheostat angle (2 deg/Ohm) with the motor's rate limit.
"""
