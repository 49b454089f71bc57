"""The ``sim`` HAL backend: one :class:`hal.sim.seat.SimulatedSeat` serving both roles.

Registered in :mod:`hal.registry` as ``sim``. The seat is built once per
:class:`hal.registry.BuildContext` (kept in ``ctx.shared["sim"]``), so a config with
``hal.sensors: sim`` and ``hal.rheostat: sim`` reads and drives the same plant. Options in
``ctx.options``:

* ``"sim.excitation"``: an :class:`hal.sim.params.ExcitationParams` replacing the section's
  (``regenctl simulate --scenario``), or a ready :class:`hal.sim.excitation.Excitation`.

``ctx.record_truth`` keeps the plant's true record at its internal rate (for evaluation).
"""

from __future__ import annotations

from typing import Any

from hal.registry import BuildContext
from hal.sim.excitation import Excitation, make_excitation
from hal.sim.params import ExcitationParams, SimSeatParams
from hal.sim.seat import SimulatedSeat, warm_kernels


def build_excitation(params: SimSeatParams, override: Any = None) -> Excitation:
    """The floor excitation of ``params`` (or of ``override``) at the plant's step and seed."""
    if isinstance(override, Excitation):
        return override
    exc: ExcitationParams = override if override is not None else params.excitation
    return make_excitation(exc, dt_s=params.dt_s, seed=params.seed)


def create(role: str, params: SimSeatParams, ctx: BuildContext) -> SimulatedSeat:
    """The simulated seat (the same object for ``sensors`` and ``rheostat``)."""
    seat = ctx.shared.get("sim")
    if seat is None:
        warm_kernels(params, ctx.log)  # before the first cycle, not in it
        excitation = build_excitation(params, ctx.options.get("sim.excitation"))
        seat = SimulatedSeat(params, excitation, ctx.clock, record_truth=ctx.record_truth)
        ctx.shared["sim"] = seat
    return seat
