"""Small interfaces between the controller and whatever provides the seat.

The controller sees three things: a :class:`SensorSource` that returns one :class:`Sample` per
cycle (with, from a backend that has one, the optional :class:`Preview` of the floor ahead), a
:class:`RheostatDrive` that takes an angle command, and a :class:`Clock` that decides
whether a cycle waits for wall time or advances virtual time. Real drivers (CAN, serial) and the
simulated seat implement the same interfaces, so the loop code is the same everywhere.

Conventions: SI units (m, m/s^2, A, V, s); degrees only at the rheostat boundary. Deflection
h = zs - zv (seat minus floor, up positive). Accelerations are dynamic (gravity removed by the
sensor's calibration).
"""

from __future__ import annotations

import abc
import ctypes
import ctypes.util
import functools
import math
import time
from dataclasses import dataclass
from enum import IntEnum


# --- errors ---------------------------------------------------------------------------------
class HalError(Exception):
    """Base of every HAL error."""


class HalInitError(HalError):
    """A backend could not be opened or configured (missing device, bad settings)."""


class HalIOError(HalError):
    """A read or write failed on an open backend."""


class HalTimeout(HalIOError):
    """A read or write did not complete in time."""


# --- samples --------------------------------------------------------------------------------
class Health(IntEnum):
    """Health of one sensor channel in one sample."""

    OK = 0
    STALE = 1  # no fresh value since the last read (frozen, dropped frame, timeout)
    OUT_OF_RANGE = 2  # outside the sensor's measuring range
    INVALID = 3  # NaN / inf / undecodable
    MISSING = 4  # channel not provided by this backend


#: Channel names, in the order of :attr:`Sample.health`.
CHANNELS: tuple[str, ...] = (
    "deflection",
    "seat_acc",
    "base_acc",
    "current",
    "voltage",
    "rheostat_angle",
)
#: Index of each channel in :attr:`Sample.health`.
CHANNEL_INDEX: dict[str, int] = {name: i for i, name in enumerate(CHANNELS)}
ALL_OK: tuple[Health, ...] = (Health.OK,) * len(CHANNELS)
#: Name of the optional preview channel (:class:`Preview`). It is not one of :data:`CHANNELS`:
#: a backend without it gives ``Sample.preview = None``, not a channel reported MISSING.
PREVIEW = "preview"


@dataclass(slots=True, frozen=True)
class Preview:
    """The floor motion ahead: what a vehicle can tell the seat of the road to come.

    A cab or front-axle sensor, or a road profile ahead, gives the cabin floor's vertical
    velocity ``lead_s`` seconds after the sample's time stamp (its own health like any other
    channel). The velocity is what the seat's model takes as its disturbance (d1 = zv' of
    Eq. 15, the floor's share of the damper force in Eq. 13); one value per sample, so a
    consumer that keeps the values of the last ``lead_s`` seconds knows the floor's trajectory
    from now to ``lead_s`` ahead.

    Attributes:
        floor_vel_mps: cabin floor velocity zv' at ``Sample.t_s + lead_s``, m/s (up positive).
        lead_s: the preview time tau, s (>= 0; 0 is the floor velocity now).
        health: the channel's :class:`Health`; the value is to be used only when ``OK``.
    """

    floor_vel_mps: float
    lead_s: float
    health: Health = Health.OK


@dataclass(slots=True, frozen=True)
class Sample:
    """One reading of every sensor channel.

    Attributes:
        t_s: acquisition time on the backend's clock, s.
        deflection_m: suspension deflection h = zs - zv, m (laser displacement sensor).
        seat_acc_mps2: seat-top vertical acceleration zs'', m/s^2.
        base_acc_mps2: seat-base (cabin floor) vertical acceleration zv'', m/s^2.
        current_a: current through the external resistance Re (after the rectifier), A.
        voltage_v: voltage across Re, V.
        rheostat_angle_deg: measured rheostat angle, degrees (2 degrees per Ohm).
        health: per-channel :class:`Health`, in :data:`CHANNELS` order.
        preview: the floor ahead (:class:`Preview`), or None from a backend without a preview
            channel (or with it switched off).
    """

    t_s: float
    deflection_m: float
    seat_acc_mps2: float
    base_acc_mps2: float
    current_a: float
    voltage_v: float
    rheostat_angle_deg: float
    health: tuple[Health, ...] = ALL_OK
    preview: Preview | None = None

    @property
    def healthy(self) -> bool:
        """True when every channel of :data:`CHANNELS` is OK (the preview has its own health)."""
        return not any(self.health)

    def channel_health(self, channel: str) -> Health:
        """Health of the named channel (one of :data:`CHANNELS`)."""
        return self.health[CHANNEL_INDEX[channel]]


# --- interfaces -----------------------------------------------------------------------------
class SensorSource(abc.ABC):
    """Provides one :class:`Sample` per control cycle."""

    def open(self) -> None:  # noqa: B027 - optional lifecycle hook
        """Acquire the device (lifecycle: configure + activate). Raises HalInitError."""

    def close(self) -> None:  # noqa: B027 - optional lifecycle hook
        """Release the device; safe to call twice."""

    @abc.abstractmethod
    def read(self) -> Sample:
        """Return the latest sample. Raises HalIOError / HalTimeout on a failed read.

        A channel that has a value but a doubtful one is reported through ``Sample.health``,
        not by raising.
        """

    def diagnostics(self) -> dict[str, int | float | str]:
        """Counters and state for status and logs (frames lost, CRC errors, bus state, ...).

        Cheap and safe to call from another thread; values are plain numbers or strings.
        """
        return {}


class RheostatDrive(abc.ABC):
    """The motor that turns the rotary rheostat (0-50 Ohm over 0-100 degrees)."""

    def open(self) -> None:  # noqa: B027 - optional lifecycle hook
        """Acquire the device. Raises HalInitError."""

    def close(self) -> None:  # noqa: B027 - optional lifecycle hook
        """Release the device; safe to call twice."""

    @abc.abstractmethod
    def command_angle(self, angle_deg: float) -> None:
        """Command the rheostat to ``angle_deg`` degrees. Raises HalIOError on failure.

        The angle reached is reported back in ``Sample.rheostat_angle_deg`` (by the sensor
        source) or by :meth:`feedback` (by the drive itself). Must return within the cycle: a
        driver that waits for a reply bounds the wait well inside one period.
        """

    def feedback(self) -> tuple[float, Health]:
        """The latest angle the drive itself measured, deg, and its health.

        ``(nan, Health.MISSING)`` when the drive does not report one (the default); the
        composition root then keeps the sensor source's ``rheostat_angle`` channel.
        """
        return (math.nan, Health.MISSING)

    def diagnostics(self) -> dict[str, int | float | str]:
        """Counters and state for status and logs (retries, timeouts, reconnects, ...)."""
        return {}


class Clock(abc.ABC):
    """Time for the control loop: wall time (run, bench) or virtual time (simulate, tests)."""

    #: True when sleeping waits for real time.
    realtime: bool = False

    @abc.abstractmethod
    def now(self) -> float:
        """Monotonic time, s."""

    @abc.abstractmethod
    def sleep_until(self, deadline_s: float) -> float:
        """Block until ``deadline_s`` (or return at once if it has passed); return now()."""


class VirtualClock(Clock):
    """Virtual time: ``sleep_until`` jumps to the deadline at once."""

    realtime = False

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline_s: float) -> float:
        if deadline_s > self._t:
            self._t = deadline_s
        return self._t

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds of virtual time pass (used to model compute time in tests)."""
        self._t += dt_s


_PR_SET_TIMERSLACK = 29


@functools.cache
def libc() -> ctypes.CDLL:
    """The C library, loaded once, with errno kept (prctl, mlockall, ...). Raises OSError."""
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _set_timer_slack_ns(ns: int) -> bool:
    """Set this thread's timer slack (prctl PR_SET_TIMERSLACK); True on success."""
    try:
        return libc().prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class WallClock(Clock):
    """Wall time on CLOCK_MONOTONIC, sleeping to absolute deadlines.

    Sleeps to ``deadline - spin_s`` then spins, which on a non-RT kernel cuts the median wake-up
    lateness from about 100 us to under 1 us at the cost of a few percent of a core (see
    shared/notes/platform-facts.md). ``spin_s = 0`` disables spinning.
    """

    realtime = True

    def __init__(self, spin_s: float = 300e-6, timer_slack_ns: int | None = 1) -> None:
        self.spin_s = max(0.0, float(spin_s))
        self.timer_slack_set = (
            _set_timer_slack_ns(timer_slack_ns) if timer_slack_ns is not None else False
        )

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> float:
        now = time.monotonic()
        coarse = deadline_s - self.spin_s - now
        if coarse > 0:
            time.sleep(coarse)
        now = time.monotonic()
        while now < deadline_s:
            now = time.monotonic()
        return now


_ANGLE = CHANNELS.index("rheostat_angle")


class DriveFeedbackSource(SensorSource):
    """A sensor source whose ``rheostat_angle`` channel comes from the drive when it reports one.

    For a config whose sensors and rheostat are different backends (sensors on CAN, the motor
    controller on a serial line): the motor controller's own reply is the measured angle.
    Where the drive reports nothing (``Health.MISSING``) the sensors' channel is kept.
    """

    def __init__(self, sensors: SensorSource, drive: RheostatDrive) -> None:
        self.sensors = sensors
        self.drive = drive

    def open(self) -> None:
        self.sensors.open()

    def close(self) -> None:
        self.sensors.close()

    def read(self) -> Sample:
        s = self.sensors.read()
        angle, health = self.drive.feedback()
        if health == Health.MISSING:
            return s
        h = list(s.health)
        h[_ANGLE] = health
        return Sample(
            s.t_s,
            s.deflection_m,
            s.seat_acc_mps2,
            s.base_acc_mps2,
            s.current_a,
            s.voltage_v,
            float(angle),
            tuple(h),
            s.preview,
        )

    def diagnostics(self) -> dict[str, int | float | str]:
        return self.sensors.diagnostics()
