"""Config section of the CAN backend (``hal.can``): bus, DBC, freshness, recovery, recording.

Imports nothing heavy (no python-can, no cantools): the config loader reads this module whenever
a config is loaded. The bus is opened with ``can.Bus(interface=..., channel=..., bitrate=...,
can_filters=..., **bus_options)``, so every python-can interface works (socketcan, pcan,
kvaser, vector, virtual, udp_multicast, ...).

Example (the bench: python-can's udp_multicast on loopback)::

    hal:
      sensors: can
      can:
        interface: udp_multicast
        channel: 239.74.163.2
        bus_options: ["port=43163"]
        dbc: config/seat.dbc

A relative ``dbc`` (or ``record_path``) is resolved against the current directory of the process
(for the systemd unit: its ``WorkingDirectory=``); give an absolute path to be independent of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.base import CHANNELS
from hal.params import param, require, section

#: Suffixes of the raw-traffic recording formats (``can.Logger`` picks the writer by suffix).
RECORD_SUFFIXES: tuple[str, ...] = (".blf", ".asc", ".log")


def _signal_ref(name: str, ref: str) -> None:
    frame, dot, sig = ref.partition(".")
    require(
        bool(frame) and dot == "." and bool(sig) and "." not in sig,
        f"{name} must be FRAME.Signal as named in the DBC, got {ref!r}",
    )


#: The preview channel's signals in ``config/seat.dbc`` (its PREVIEW frame).
PREVIEW_SIGNAL = "PREVIEW.PreviewFloorVel"
PREVIEW_LEAD_SIGNAL = "PREVIEW.PreviewLead"


@dataclass(frozen=True)
class CanSignalsParams:
    """Which DBC signal carries each channel (``FRAME.Signal``)."""

    deflection: str = param("LASER_DEFLECTION.Deflection", doc="deflection h, m")
    seat_acc: str = param("IMU_ACCEL.SeatAcc", doc="seat-top acceleration zs'', m/s^2")
    base_acc: str = param("IMU_ACCEL.BaseAcc", doc="seat-base acceleration zv'', m/s^2")
    current: str = param("LOAD_POWER.LoadCurrent", doc="current through Re, A")
    voltage: str = param("LOAD_POWER.LoadVoltage", doc="voltage across Re, V")
    rheostat_angle: str = param("RHEO_STATUS.RheoAngle", doc="measured rheostat angle, deg")
    rheostat_status: str = param(
        "RHEO_STATUS.RheoSt_Status",
        doc="rheostat controller state (choice SENSOR_FAULT invalidates the angle)",
    )
    command: str = param("RHEO_CMD.RheoCmd_Angle", doc="rheostat angle command, deg")
    preview: str = param(
        "",
        doc="the preview channel (optional): the signal of the floor velocity zv' a preview "
        f"time ahead, m/s; in config/seat.dbc {PREVIEW_SIGNAL}. Never waited for; its faults "
        "never make a control channel unhealthy. Empty (the default): no preview channel, "
        "Sample.preview is None (a vehicle without a preview sensor)",
    )
    preview_lead: str = param(
        PREVIEW_LEAD_SIGNAL,
        doc="the preview time the sender measured the preview for, s (a signal of the "
        "preview's frame)",
    )

    def __post_init__(self) -> None:
        for name in (*CHANNELS, "rheostat_status", "command"):
            _signal_ref(name, getattr(self, name))
        _signal_ref("preview_lead", self.preview_lead)
        if self.preview:
            _signal_ref("preview", self.preview)
            require(
                self.preview_lead.partition(".")[0] == self.preview.partition(".")[0],
                f"preview_lead must be a signal of the preview's frame "
                f"{self.preview.partition('.')[0]}, got {self.preview_lead!r}",
            )


def _timeout(doc: str) -> float:
    return param(0.03, unit="s", doc=doc, lo=0.001, hi=10.0)


@dataclass(frozen=True)
class CanTimeoutsParams:
    """Freshness timeout per channel: older than this since its last valid frame -> STALE.

    The default, 0.03 s, is three 10 ms frame periods: one or two lost frames pass, a third
    makes the channel stale.
    """

    deflection: float = _timeout("deflection frame freshness timeout")
    seat_acc: float = _timeout("seat acceleration freshness timeout")
    base_acc: float = _timeout("base acceleration freshness timeout")
    current: float = _timeout("load current freshness timeout")
    voltage: float = _timeout("load voltage freshness timeout")
    rheostat_angle: float = _timeout("rheostat status (measured angle) freshness timeout")
    preview: float = _timeout("preview frame freshness timeout (the preview goes STALE)")


@dataclass(frozen=True)
class CanE2EParams:
    """End-to-end checks of each received frame kind (after AUTOSAR E2E profiles 1 and 2).

    A frame kind is one DBC frame (arbitration id, 11-bit, classic CAN, its DBC length). Its
    counter must advance as one sender's would: by 1 to ``max_delta_counter`` per frame, never
    faster than the frame's DBC cycle time allows, never repeating with other contents. See
    :mod:`hal.can.e2e` for the states (NODATA, INIT, VALID, INVALID) and the verdicts.
    """

    max_delta_counter: int = param(
        3,
        doc="largest accepted alive-counter step between two frames of one kind (1 + frames "
        "lost; AUTOSAR MaxDeltaCounter); a larger step within the timeout is a wrong sequence",
        lo=1,
        hi=14,
    )
    early_ratio: float = param(
        0.5,
        doc="a frame whose counter advanced by 1 arriving sooner than this fraction of its DBC "
        "cycle time after the last accepted one is early and discarded: one sender cannot send "
        "it then (0: no timing check)",
        lo=0.0,
        hi=0.95,
    )
    init_frames: int = param(
        2,
        doc="consecutive good frames before a frame kind is VALID at start and after a "
        "timeout (the first one sets the reference counter)",
        lo=1,
        hi=1000,
    )
    recovery_frames: int = param(
        10,
        doc="consecutive good frames before an INVALID frame kind is VALID again",
        lo=1,
        hi=10000,
    )
    window: int = param(
        10,
        doc="frames of one kind over which errors are counted (AUTOSAR WindowSize); this many "
        "frames within window - 2 cycle times are more than one sender sends (INVALID)",
        lo=3,
        hi=1000,
    )
    max_errors: int = param(
        2,
        doc="corrupted frames (CRC, DLC) tolerated within the window; one more makes the kind "
        "INVALID. A counter repeated with other contents, a wrong sequence or too many frames "
        "make it INVALID at once (a second sender)",
        lo=0,
        hi=999,
    )

    def __post_init__(self) -> None:
        require(
            self.max_errors < self.window,
            f"max_errors ({self.max_errors}) must be below window ({self.window})",
        )


@dataclass(frozen=True)
class CanParams:
    """The CAN bus and the frames on it."""

    interface: str = param(
        "socketcan",
        doc="python-can interface: socketcan, pcan, kvaser, vector, virtual, udp_multicast, ...",
    )
    channel: str = param(
        "can0", doc="python-can channel (can0, PCAN_USBBUS1, a multicast group, ...)"
    )
    bitrate: int = param(
        500000,
        unit="bit/s",
        doc="nominal bitrate; 0 = leave the interface's setting (socketcan: set by ip link)",
        lo=0,
        hi=1000000,
    )
    bus_options: tuple[str, ...] = param(
        (),
        doc='extra can.Bus keyword arguments as "key=value" (e.g. "port=43163", "serial=1234")',
    )
    dbc: str = param(
        "config/seat.dbc", doc="DBC file of the frames (relative: to the current directory)"
    )
    node: str = param("REGENCTL", doc="this daemon's node name in the DBC (senders/receivers)")
    receive_ids: tuple[int, ...] = param(
        (),
        doc="receive filter: frame ids to accept; empty = the DBC frames that `node` receives",
        lo=0,
        hi=0x7FF,
    )
    absent: tuple[str, ...] = param(
        (), doc="channels not on this bus: reported MISSING instead of STALE"
    )
    signals: CanSignalsParams = section(CanSignalsParams, doc="DBC signal of each channel")
    timeouts: CanTimeoutsParams = section(CanTimeoutsParams, doc="freshness timeout per channel")
    e2e: CanE2EParams = section(CanE2EParams, doc="end-to-end checks of each received frame kind")
    recovery_interval_s: float = param(
        1.0,
        unit="s",
        doc="after a bus error or bus-off: wait this long, then re-open the bus (repeatedly)",
        lo=0.01,
        hi=60.0,
    )
    send_timeout_s: float = param(
        0.0005,
        unit="s",
        doc="longest wait for room in the transmit queue; a full queue is a send error",
        lo=0.0,
        hi=0.005,
    )
    send_errors_to_reopen: int = param(
        5,
        doc="consecutive failed sends (timeouts, full queue) that count as a bus fault and "
        "re-open the bus; fewer only fail that command",
        lo=1,
        hi=1000,
    )
    frame_driven: bool = param(
        False,
        doc="start each control cycle when the period's sensor frames have all arrived (woken "
        "by the bus), up to half a frame cycle before its grid point, not on the grid point "
        "after them; a period whose frames are late waits for the grid point as before "
        "(real-time runs on an interface with a descriptor)",
    )
    commander_probe_s: float = param(
        0.05,
        unit="s",
        doc="before its first command the CAN rheostat drive listens this long for another "
        "node's rheostat commands; one heard refuses the start (one commander per rheostat; "
        "0: no probe)",
        lo=0.0,
        hi=5.0,
    )
    max_frames_per_read: int = param(
        256,
        doc="most frames drained from the bus per cycle (a flood cannot hold the cycle)",
        lo=1,
        hi=100000,
    )
    record_path: str = param(
        "", doc="record raw traffic (both directions) to this file: .blf, .asc or .log (candump)"
    )

    def __post_init__(self) -> None:
        require(bool(self.interface.strip()), "interface must name a python-can interface")
        for opt in self.bus_options:
            key, eq, _ = opt.partition("=")
            require(
                eq == "=" and key.strip().isidentifier(),
                f'bus_options entries must be "key=value", got {opt!r}',
            )
            require(
                key.strip() not in ("interface", "channel", "bitrate", "can_filters"),
                f"bus_options: {key.strip()} has its own option",
            )
        for ch in self.absent:
            require(ch in CHANNELS, f"absent: {ch!r} is not a channel ({', '.join(CHANNELS)})")
        if self.record_path:
            require(
                self.record_path.lower().endswith(RECORD_SUFFIXES),
                f"record_path must end in {', '.join(RECORD_SUFFIXES)}, got {self.record_path!r}",
            )
        require(bool(self.dbc), "dbc must name the DBC file")
        require(
            math.isfinite(self.recovery_interval_s), "recovery_interval_s must be a finite number"
        )

    def bus_kwargs(self) -> dict[str, object]:
        """``bus_options`` as keyword arguments: ints, floats, true/false converted."""
        out: dict[str, object] = {}
        for opt in self.bus_options:
            key, _, raw = opt.partition("=")
            out[key.strip()] = _parse_scalar(raw.strip())
        return out


def _parse_scalar(raw: str) -> object:
    low = raw.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(raw, 0) if kind is int else kind(raw)
        except ValueError:
            continue
    return raw
