"""A python-can bus for tests whose frames arrive at scheduled times of a virtual clock.

Frames are scheduled ahead with their receive time stamps; ``recv`` hands out only those whose
time has come on the clock, in time order, stamped with that time (as a kernel stamps them). A
daemon side reading at its cycle deadlines then sees exactly what a real bus would have
delivered by then: a frame sent between two reads waits for the second.
"""

from __future__ import annotations

import heapq
import itertools
from typing import Any

import can

from hal.base import VirtualClock
from hal.can.codec import FrameCodec


class TimedBus(can.BusABC):
    """Frames delivered at their scheduled time on ``clock``; sent frames are kept."""

    def __init__(self, clock: VirtualClock, channel: str = "timed", **kwargs: object) -> None:
        super().__init__(channel=channel)
        self.clock = clock
        self._heap: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()
        self.sent: list[can.Message] = []

    def schedule(self, t_s: float, frame_id: int, data: bytes, **flags: Any) -> None:
        """Deliver a frame with this id and payload at ``t_s`` (flags: ``is_extended_id``,
        ``is_fd``, ``is_remote_frame``, ``dlc``)."""
        flags.setdefault("is_extended_id", False)
        msg = can.Message(timestamp=t_s, arbitration_id=frame_id, data=data, **flags)
        heapq.heappush(self._heap, (t_s, next(self._seq), msg))

    def pending(self) -> int:
        return len(self._heap)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        heap = self._heap
        if heap and heap[0][0] <= self.clock.now():
            return heapq.heappop(heap)[2], False
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


class TimedFactory:
    """``can.Bus`` replacement handing out one :class:`TimedBus`."""

    def __init__(self, clock: VirtualClock) -> None:
        self.bus = TimedBus(clock)

    def __call__(self, interface: str, channel: str, **kwargs: object) -> TimedBus:
        return self.bus


class RealSensors:
    """The seat's four sensor frames, as its ECUs send them: one set per period.

    The deflection is a ramp (a new value every frame, never repeated), so a value seen in a
    sample tells which frame it came from.
    """

    def __init__(self, dbc: str) -> None:
        self.tx = FrameCodec.from_file(dbc)
        self.deflections: set[float] = set()

    @staticmethod
    def deflection(k: int) -> float:
        return round(-0.03 + 1e-4 * k, 5)

    def schedule(self, bus: TimedBus, k: int, t_s: float) -> bytes:
        """Period ``k``'s frames from ``t_s`` on (20 us apart); returns the LASER payload."""
        h = self.deflection(k)
        self.deflections.add(h)
        frames = (
            ("LASER_DEFLECTION", {"Deflection": h}),
            ("IMU_ACCEL", {"SeatAcc": 0.1 + 1e-3 * (k % 7), "BaseAcc": -0.2}),
            ("LOAD_POWER", {"LoadCurrent": 0.3 + 1e-3 * (k % 5), "LoadVoltage": 4.0}),
            ("RHEO_STATUS", {"RheoAngle": 50.0 + 0.1 * (k % 3), "RheoSt_Status": 0}),
        )
        laser = b""
        for j, (name, values) in enumerate(frames):
            fid, data = self.tx.encode(name, values)
            bus.schedule(t_s + 20e-6 * j, fid, bytes(data))
            if j == 0:
                laser = bytes(data)
        return laser
