"""Config section ``hal.serial``: the rheostat motor controller on a serial line.

Loaded whenever a config is read, so it imports nothing but :mod:`hal.params` (no pyserial).
The protocol itself is described in :mod:`hal.serial.protocol`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.params import param

#: Bytes of one exchange (an 8-byte request and a 12-byte reply, see hal.serial.protocol).
EXCHANGE_BYTES = 8 + 12
#: Bits per byte on an 8N1 line (start + 8 data + stop).
BITS_PER_BYTE = 10


#: What a further attempt needs beyond the line time, s: the host's own part of an exchange
#: (encode and write the request, wake on the reply, read and check it). A pty round trip on this
#: VM takes 58 us at p50 and 119 us at p99 (platform-facts.md), a USB serial adapter adds its
#: 125 us-1 ms polling, and the device's turnaround comes on top; the bench's shortest command
#: took the line time + 0.35 ms. An attempt left less than the line time + this has practically
#: no chance; a larger margin would start skipping attempts a fast device answers in time.
ATTEMPT_MARGIN_S = 100e-6


def line_time_s(baudrate: int, n_bytes: int = EXCHANGE_BYTES) -> float:
    """Time ``n_bytes`` take on an 8N1 line at ``baudrate``, s."""
    return n_bytes * BITS_PER_BYTE / baudrate


def min_attempt_s(baudrate: int) -> float:
    """The least budget left in which a further attempt is started, s: one exchange on the line
    at ``baudrate`` plus :data:`ATTEMPT_MARGIN_S` (1.84 ms at 115200 baud)."""
    return line_time_s(baudrate) + ATTEMPT_MARGIN_S


@dataclass(frozen=True)
class SerialParams:
    """The serial line to the rheostat's motor controller and how patiently it is asked.

    One :meth:`~hal.serial.backend.SerialRheostatDrive.command_angle` sends a SET_ANGLE request
    and waits at most ``reply_timeout_s`` for its reply; after a timeout it tries again, at most
    ``retries`` times, while the rest of ``cycle_budget_s`` (counted from the call) still holds
    one exchange on the line plus a 0.1 ms margin (:func:`min_attempt_s`: 1.84 ms at 115200
    baud). A further attempt waits for its reply until ``reply_timeout_s`` after it starts or
    the end of the budget, whichever comes first, so the command never takes longer than
    ``cycle_budget_s``, which must stay inside the control period. With the bench's 4 ms timeout
    and 8 ms budget the retry gets the last 4 ms less the first attempt's overrun. A ``retries``
    that could never run (less than :func:`min_attempt_s` left after one ``reply_timeout_s``)
    is refused.
    """

    url: str = param(
        "/dev/ttyUSB0",
        doc="pyserial URL or device path: /dev/ttyUSB0, a pty symlink, socket://host:port, loop://",
    )
    baudrate: int = param(115200, unit="bit/s", doc="line speed (8N1)", lo=1200, hi=4_000_000)
    reply_timeout_s: float = param(
        0.003,
        unit="s",
        doc="wait for one reply (an exchange takes 1.74 ms at 115200 baud)",
        lo=1e-4,
        hi=0.1,
    )
    retries: int = param(
        1,
        doc="further attempts after a timeout, each started while the rest of cycle_budget_s "
        "holds one exchange on the line + 0.1 ms, and cut short at the budget's end",
        lo=0,
        hi=5,
    )
    cycle_budget_s: float = param(
        0.0065,
        unit="s",
        doc="longest one command may take, all attempts included; below the control period",
        lo=1e-4,
        hi=0.5,
    )
    stale_after_s: float = param(
        0.035,
        unit="s",
        doc="feedback is STALE when the newest valid reply is older than this",
        lo=0.001,
        hi=10.0,
    )
    reconnect_interval_s: float = param(
        0.5, unit="s", doc="retry opening a lost port this often (off the control thread)", lo=0.01
    )
    angle_tolerance_deg: float = param(
        1.0, unit="deg", doc="measured within this of the target counts as reached", lo=0.0, hi=10.0
    )
    open_probe_timeout_s: float = param(
        0.2,
        unit="s",
        doc="at open, wait this long for the device to answer a READ (logged, not fatal)",
        lo=0.0,
        hi=5.0,
    )
    tcp_nodelay: bool = param(
        True, doc="socket:// URLs: disable Nagle's algorithm (otherwise replies may wait ~40 ms)"
    )

    def __post_init__(self) -> None:
        if not isinstance(self.url, str) or not self.url.strip():
            raise ValueError(f"url must be a pyserial URL or device path, got {self.url!r}")
        for name in ("reply_timeout_s", "cycle_budget_s", "stale_after_s", "reconnect_interval_s"):
            value = getattr(self, name)
            if not (0.0 < value < math.inf):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.reply_timeout_s > self.cycle_budget_s:
            raise ValueError(
                f"reply_timeout_s ({self.reply_timeout_s:g} s) must not exceed cycle_budget_s "
                f"({self.cycle_budget_s:g} s)"
            )
        need = line_time_s(self.baudrate)
        if self.reply_timeout_s <= need:
            raise ValueError(
                f"reply_timeout_s ({self.reply_timeout_s:g} s) is shorter than one exchange on "
                f"the line at {self.baudrate} baud ({need * 1e3:.2f} ms for {EXCHANGE_BYTES} "
                f"bytes): raise baudrate or reply_timeout_s"
            )
        least = min_attempt_s(self.baudrate)
        if self.retries > 0 and self.cycle_budget_s - self.reply_timeout_s < least:
            raise ValueError(
                f"retries ({self.retries}) could never be used: a first attempt that times out "
                f"after reply_timeout_s ({self.reply_timeout_s:g} s) leaves less of "
                f"cycle_budget_s ({self.cycle_budget_s:g} s) than a further attempt needs "
                f"({least * 1e3:.2f} ms: one exchange on the line at {self.baudrate} baud + "
                f"{ATTEMPT_MARGIN_S * 1e3:g} ms): set retries to 0, or raise cycle_budget_s or "
                f"lower reply_timeout_s"
            )
