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
from hal.sim.seat import SimulatedSeat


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


#: The plants (``SimSeatParams.plant``) whose kernels this process has loaded.
_WARM: set[str] = set()
#: :func:`warm_kernels` says it is compiling when loading takes longer than this, s.
COMPILE_NOTICE_S = 2.0


def warm_kernels(params: SimSeatParams, log: Any = None) -> float:
    """Load the numba kernels a seat with ``params`` runs, or compile them on the first run
    after an install, before the real seat's first read needs them.

    The first call of a kernel loads it from numba's cache (about 0.5 s) or, with the cache
    empty, compiles it: 9-50 s, which inside the first cycle of ``regenctl run`` skipped 298
    periods of a 3 s run. This runs a throwaway seat for two periods of virtual time instead,
    once per process and plant. ``log`` (structlog-style, or None) gets
    ``sim_kernels_compiling`` when the wait exceeds :data:`COMPILE_NOTICE_S` (from a timer
    thread, while it lasts) and ``sim_kernels_ready`` with the seconds after such a wait.
    Returns the seconds taken (0.0 when already loaded).
    """
    if params.plant in _WARM:
        return 0.0
    import threading
    import time

    from hal.base import VirtualClock

    t0 = time.monotonic()
    notice = None
    if log is not None:
        notice = threading.Timer(
            COMPILE_NOTICE_S,
            lambda: log.info(
                "sim_kernels_compiling",
                plant=params.plant,
                detail="numba compiles the simulated seat on its first run after an install "
                "(10-60 s, once; later starts load it from the cache)",
            ),
        )
        notice.daemon = True
        notice.start()
    try:
        clock = VirtualClock()
        seat = SimulatedSeat(params, build_excitation(params), clock)
        seat.open()
        clock.advance(0.02)
        seat.command_angle(10.0)
        seat.read()
        seat.close()
    finally:
        if notice is not None:
            notice.cancel()
    took = time.monotonic() - t0
    _WARM.add(params.plant)
    if log is not None and took > COMPILE_NOTICE_S:
        log.info("sim_kernels_ready", plant=params.plant, seconds=round(took, 1))
    return took
