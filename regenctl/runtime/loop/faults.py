"""Fault bookkeeping of the loop: which channels a sample has bad, and the throttled fault log.

:class:`FaultLog` counts every cycle of every fault kind and logs each kind when it starts,
while it lasts and when it clears, at most once every ``fault_log_interval_s``.
"""

from __future__ import annotations

from math import isfinite
from typing import Any

from hal.base import CHANNEL_INDEX, Sample
from regenctl.runtime.telemetry.schema import HEALTH_BITS, PREVIEW_BIT

_VALUE_FIELDS = (
    ("deflection", "deflection_m"),
    ("seat_acc", "seat_acc_mps2"),
    ("base_acc", "base_acc_mps2"),
    ("current", "current_a"),
    ("voltage", "voltage_v"),
    ("rheostat_angle", "rheostat_angle_deg"),
)


def health_mask(sample: Sample) -> int:
    """Bit mask of unhealthy channels (bit i set when ``CHANNELS[i]`` is not OK), and the
    preview's bit when the sample has a preview that is not OK (:func:`preview_bad`)."""
    mask = 0
    for i, h in enumerate(sample.health):
        if h:
            mask |= 1 << i
    if sample.preview is not None and preview_bad(sample):
        mask |= PREVIEW_BIT
    return mask


def preview_bad(sample: Sample) -> bool:
    """True when the sample's preview (it has one) reports a fault or has a value or lead that
    is not a finite number (a lead below zero too: a 'preview' of the past)."""
    p = sample.preview
    return bool(p.health) or not (isfinite(p.floor_vel_mps) and isfinite(p.lead_s)) or p.lead_s < 0


def nonfinite_mask(sample: Sample) -> int:
    """Bits of the channels whose value is NaN or infinite (whatever their health says)."""
    mask = 0
    for channel, attr in _VALUE_FIELDS:
        if not isfinite(getattr(sample, attr)):
            mask |= 1 << CHANNEL_INDEX[channel]
    return mask


def channel_names(mask: int) -> list[str]:
    """Channel names of the bits set in ``mask`` (:data:`~regenctl.runtime.telemetry.schema.
    HEALTH_BITS`: the sensor channels, then the preview)."""
    return [HEALTH_BITS[i] for i in range(len(HEALTH_BITS)) if mask >> i & 1]


class FaultLog:
    """Throttled fault events per kind: at most one log line every ``interval_s``.

    A fault is logged when it starts (``fault``), while it lasts (``fault_ongoing``) and when
    it clears (``fault_cleared``), but never more often than once per ``interval_s`` for the
    same kind, also when it keeps coming and going: starts inside the interval are counted
    and reported with the next line (``episodes_not_logged``). ``counts`` has every cycle.
    """

    def __init__(self, log: Any, interval_s: float) -> None:
        self.log = log
        self.interval_s = interval_s
        self.active: dict[str, dict[str, Any]] = {}
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._not_logged: dict[str, int] = {}

    def _may_log(self, kind: str, now: float) -> bool:
        last = self._last_log.get(kind)
        if last is not None and now - last < self.interval_s:
            return False
        self._last_log[kind] = now
        return self.log is not None

    def raise_(self, kind: str, now: float, **details: Any) -> None:
        """Note that fault ``kind`` happened in this cycle."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        st = self.active.get(kind)
        if st is None:
            st = self.active[kind] = {"since": now, "n": 1, "logged": False}
            if self._may_log(kind, now):
                st["logged"] = True
                self.log.warning(
                    "fault",
                    fault=kind,
                    t_s=round(now, 4),
                    episodes_not_logged=self._not_logged.pop(kind, 0),
                    **details,
                )
            else:
                self._not_logged[kind] = self._not_logged.get(kind, 0) + 1
            return
        st["n"] += 1
        if self._may_log(kind, now):
            st["logged"] = True
            self.log.warning(
                "fault_ongoing",
                fault=kind,
                t_s=round(now, 4),
                cycles=int(st["n"]),
                for_s=round(now - st["since"], 3),
                episodes_not_logged=self._not_logged.pop(kind, 0),
                **details,
            )

    def clear(self, kind: str, now: float) -> None:
        """Note that fault ``kind`` did not happen in this cycle."""
        st = self.active.pop(kind, None)
        if st is not None and st["logged"] and self.log is not None:
            self.log.info(
                "fault_cleared",
                fault=kind,
                t_s=round(now, 4),
                cycles=int(st["n"]),
                lasted_s=round(now - st["since"], 3),
            )
