"""Helpers for the serial rheostat tests: a device on a pty, a fake clock, a scripted port."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest

from hal.serial.params import SerialParams
from hal.serial.protocol import Status, decode_request, encode_reply
from hal.serial.server import PtyMaster, RheostatServer, open_pty_pair


@dataclass
class Motor:
    """A trivially simple motor: the measured angle is the last target; status set by the test."""

    angle_deg: float = 50.0
    status: int = int(Status.REACHED)
    targets: list[float] = field(default_factory=list)

    def set_angle(self, angle_deg: float) -> None:
        self.targets.append(angle_deg)
        self.angle_deg = angle_deg

    def get_state(self) -> tuple[float, int]:
        return self.angle_deg, self.status


@dataclass
class Device:
    """A served pty: the motor, the server and the pty's master (with its symlink)."""

    motor: Motor
    server: RheostatServer
    master: PtyMaster
    link: str

    def stop(self) -> None:
        self.server.stop()
        self.master.close()


def start_device(link: str, motor: Motor | None = None, byte_time_s: float | None = None) -> Device:
    """Serve ``motor`` on a new pty symlinked at ``link``."""
    motor = motor or Motor()
    master, _slave = open_pty_pair(link)
    server = RheostatServer(master, motor.set_angle, motor.get_state, byte_time_s=byte_time_s)
    server.start()
    return Device(motor, server, master, link)


@pytest.fixture
def device(tmp_path) -> Iterator[Device]:
    dev = start_device(os.fspath(tmp_path / "rheostat"))
    yield dev
    dev.stop()


def params(url: str, **kw) -> SerialParams:
    """Serial params for tests: no probe wait at open unless asked."""
    kw.setdefault("open_probe_timeout_s", 0.0)
    kw.setdefault("reconnect_interval_s", 0.02)
    return SerialParams(url=url, **kw)


class FakeClock:
    """Monotonic time that moves only by ``step_s`` per call (deterministic deadlines).

    :meth:`stall` makes it jump once, as the VM does when it pauses. ``looks`` lists every
    value returned.
    """

    def __init__(self, step_s: float = 1e-3) -> None:
        self.t = 1000.0
        self.step_s = step_s
        self.calls = 0
        self.looks: list[float] = []
        self._stalls: list[tuple[float, float]] = []

    def stall(self, at: float, to: float) -> None:
        """The first call at or after ``at`` returns ``to`` instead (a pause until ``to``)."""
        self._stalls.append((at, to))

    def __call__(self) -> float:
        self.calls += 1
        self.t += self.step_s
        for stall in list(self._stalls):
            if self.t >= stall[0]:
                self._stalls.remove(stall)
                self.t = max(self.t, stall[1])
        self.looks.append(self.t)
        return self.t

    def look_before(self, t: float) -> float:
        """The value returned just before the look that returned ``t``."""
        return self.looks[self.looks.index(t) - 1]


class ScriptedPort:
    """A port without a file descriptor: records writes, returns scripted bytes on read.

    ``respond(request_bytes) -> bytes`` produces what the next reads return after each write.
    """

    def __init__(self, respond: Callable[[bytes], bytes] | None = None) -> None:
        self.respond = respond
        self.written: list[bytes] = []
        self._rx = bytearray()
        self.closed = False

    def write(self, data: bytes) -> int:
        self.written.append(bytes(data))
        if self.respond is not None:
            self._rx += self.respond(bytes(data))
        return len(data)

    def read(self, n: int) -> bytes:
        out = bytes(self._rx[:n])
        del self._rx[:n]
        return out

    def feed(self, data: bytes) -> None:
        self._rx += data

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def close(self) -> None:
        self.closed = True


class TimedPort(ScriptedPort):
    """A device on a fake clock: the reply to request ``i`` can be read ``delays_s[i]`` after the
    request was written (never for None or past the end of the list).

    Reply ``i`` reports the measured angle ``100 + i``, so a test sees which reply was taken.
    """

    def __init__(self, clock: FakeClock, delays_s: list[float | None]) -> None:
        super().__init__()
        self.clock = clock
        self.delays_s = list(delays_s)
        self.t_written: list[float] = []
        self._due: list[tuple[float, bytes]] = []

    def write(self, data: bytes) -> int:
        i = len(self.written)
        self.written.append(bytes(data))
        self.t_written.append(self.clock.t)
        delay = self.delays_s[i] if i < len(self.delays_s) else None
        if delay is not None:
            r = decode_request(data)
            reply = encode_reply(r.seq, r.cmd, 100.0 + i, r.angle_deg, int(Status.REACHED))
            self._due.append((self.clock.t + delay, reply))
        return len(data)

    def read(self, n: int) -> bytes:
        now = self.clock.t
        self._rx += b"".join(reply for due, reply in self._due if due <= now)
        self._due = [(due, reply) for due, reply in self._due if due > now]
        return super().read(n)
