"""The bench's plant process: the simulated seat in real time behind CAN and a serial line.

``regenctl plant --config config/bench.yaml`` (or ``python -m hal.sim.bench --config ...``)
runs a :class:`hal.sim.seat.SimulatedSeat` (the config's ``hal.sim`` section with its excitation)
on the wall clock and speaks to the daemon exactly as the seat's hardware would:

* every control period it publishes the sensor frames of ``config/seat.dbc`` through
  :class:`hal.can.node.SeatCanNode` (the config's ``hal.can`` section: udp_multicast on the
  bench, socketcan/vcan0 elsewhere), the rheostat's status frame included;
* it serves the rheostat motor controller on a pty (:class:`hal.serial.server.RheostatServer`)
  whose slave is symlinked at ``hal.serial.url``, with the line time of ``hal.serial.baudrate``
  added to each reply; or, when the config has ``hal.rheostat: can``, it takes the rheostat
  commands from the CAN bus as they arrive: between two publications the plant's loop waits on
  the bus (select on its descriptor) rather than sleeping, and acts on each command at once, as
  the motor controller's receive interrupt would. One thread does both, so taking a command
  never contends for the GIL with publishing (on udp_multicast every frame the plant sends
  comes back to its own socket: a second thread would wake on each). Commands go through the
  E2E checks of the command frame: with two commanders on ``RHEO_CMD`` the plant takes
  neither, holds, and reports ``NO_COMMAND``.

Sensor faults. A channel of ``hal.sim.faults`` in ``freeze`` mode freezes its CAN frame as a
frozen ECU would: the frame is sent again as it was (same alive counter, same payload), so the
daemon sees repeated frames and the channel goes stale. In ``dropout`` mode a lost reading is a
frame not sent (its counter does not advance). Both stay detectable on the daemon's side; a
fresh counter on a frozen value would not be.

Preview. With ``hal.sim.preview.enabled`` and ``hal.can.signals.preview`` naming the PREVIEW
frame's signal, the plant sends the seat's preview (the floor velocity ``lead_s`` ahead, its
lead; SNA when the simulated preview is INVALID) in that frame every period, its freeze and
dropout faults (``hal.sim.faults.preview``) as for the sensors above. Without either, no PREVIEW
frame goes out, as on a vehicle without a preview sensor.

Timing. Sensor frames go out ``lead_s`` before each of the daemon's deadlines, on the same
absolute grid the daemon uses (``t = k / loop.rate_hz + loop.phase_offset_s`` on
CLOCK_MONOTONIC, which every process on the host shares), so the daemon's cycle finds a fresh
sample, as a synchronised sensor bus gives it. The two numbers are read from the file's ``loop``
section; nothing of the controller is imported.

Start. With ``wait_for_command`` (the default) the plant holds still at its equilibrium,
publishing that state, until the first rheostat command arrives; its plant time 0 is that
moment. A bench run therefore covers the same stretch of road as ``regenctl simulate`` with the
same seed, from the same initial state, controlled from the start.

Record. With a record path the plant writes its own truth, one row per period, to a CSV
(:data:`RECORD_COLUMNS`): commanded and actual angle and resistance, harvested power, the
published sensor values, and when the first rheostat command after each publication arrived.
Every command is logged next to it with its arrival time (:func:`requests_path`: the serial
SET_ANGLE requests; :func:`can_commands_path`: the ``RHEO_CMD`` frames taken).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import gc
import math
import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hal.base import CHANNELS, Clock, HalInitError, Health, Sample, WallClock
from hal.can.e2e import INVALID as E2E_INVALID
from hal.params import ConfigError, load_section, load_yaml, param

#: Columns of the plant's record CSV (SI units; angles deg; ``*_mono_s``: CLOCK_MONOTONIC).
RECORD_COLUMNS: tuple[str, ...] = (
    "plant_t_s",
    "wake_mono_s",
    "pub_mono_s",
    "angle_cmd_deg",
    "angle_deg",
    "re_cmd_ohm",
    "re_ohm",
    "power_w",
    "load_current_a",
    "load_voltage_v",
    "deflection_m",
    "seat_acc_mps2",
    "base_acc_mps2",
    "cmd_rx_mono_s",
    "commands",
    "missed",
)
#: Columns of the serial command log next to the record (:func:`requests_path`): the arrival
#: time of every SET_ANGLE request (CLOCK_MONOTONIC, s), its seq and angle (deg).
REQUEST_COLUMNS: tuple[str, ...] = ("rx_mono_s", "seq", "angle_deg")
#: GIL switch interval of the plant process, s (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0005
#: The plant's publishing lead when the daemon's cycle is frame-driven (hal.can.frame_driven),
#: s: its frames must be in before the grid point, within the half period a cycle may start
#: early; publishing takes 0.2-1.3 ms on this VM (p90 at load average 4).
FRAME_DRIVEN_LEAD_S = 0.002
#: Rows written between flushes of the record files to the OS.
_RECORD_BATCH = 100
#: CAN rheostat status codes (config/seat.dbc, RHEO_STATUS.RheoSt_Status).
_CAN_OK, _CAN_NO_COMMAND, _CAN_MOTOR_FAULT = 0, 1, 2


@dataclass(frozen=True)
class PlantParams:
    """How the plant process runs (command-line options of ``regenctl plant``)."""

    period_s: float = param(
        0.01, unit="s", doc="publishing period (the daemon's loop period)", lo=1e-4, hi=1.0
    )
    phase_s: float = param(
        0.0007, unit="s", doc="the daemon's deadline phase (loop.phase_offset_s)", lo=0.0, hi=1.0
    )
    lead_s: float = param(
        0.0006,
        unit="s",
        doc="start publishing this long before the daemon's deadline (reading the seat and "
        "sending its frames takes 0.2-0.3 ms here; with hal.can.frame_driven the default is "
        "FRAME_DRIVEN_LEAD_S: the daemon's cycle starts when the frames are in, so a longer "
        "lead costs no latency and keeps a slow publication inside its period)",
    )
    wait_for_command: bool = param(
        True, doc="hold the plant at rest until the first rheostat command (plant time 0)"
    )
    line_delay: bool = param(
        True, doc="delay serial replies by the line time at hal.serial.baudrate (8N1)"
    )
    record_path: str = param("", doc="CSV of the plant's truth, one row per period ('' = none)")
    angle_tolerance_deg: float = param(
        0.5, unit="deg", doc="rheostat within this of its target reports REACHED", lo=0.0
    )
    realtime_priority: int = param(
        0, doc="SCHED_FIFO priority of the publishing and serial threads (0: normal)", lo=0, hi=99
    )

    def __post_init__(self) -> None:
        if not 0.0 <= self.lead_s < self.period_s:
            raise ValueError(f"lead_s must be in [0, period_s), got {self.lead_s!r}")


def requests_path(record_path: str | os.PathLike[str]) -> str:
    """The serial command log written next to the record: ``plant.csv`` -> ``plant.serial.csv``."""
    root, ext = os.path.splitext(os.fspath(record_path))
    return f"{root}.serial{ext or '.csv'}"


def can_commands_path(record_path: str | os.PathLike[str]) -> str:
    """The CAN command log next to the record (``hal.rheostat: can``): ``plant.can.csv``, with
    :data:`REQUEST_COLUMNS` (the alive counter as ``seq``)."""
    root, ext = os.path.splitext(os.fspath(record_path))
    return f"{root}.can{ext or '.csv'}"


class HeldClock(Clock):
    """Wall time that stands still until :meth:`release`, then runs on from where it stood."""

    realtime = True

    def __init__(self, wall: WallClock) -> None:
        self._wall = wall
        self._held_at = wall.now()
        self._offset = 0.0
        self._running = False

    @property
    def running(self) -> bool:
        return self._running

    def release(self) -> float:
        """Start the clock; return the wall time (monotonic) of that moment."""
        now = self._wall.now()
        if not self._running:
            self._offset = now - self._held_at
            self._running = True
        return now

    def now(self) -> float:
        return self._wall.now() - self._offset if self._running else self._held_at

    def sleep_until(self, deadline_s: float) -> float:
        raise NotImplementedError("the plant's loop sleeps on the wall clock")


def daemon_grid(path: str | os.PathLike[str]) -> tuple[float, float]:
    """``(period_s, phase_s)`` of the daemon's loop from the file's ``loop`` section (only
    ``rate_hz`` and ``phase_offset_s`` are read; defaults 100 Hz and 0.0007 s)."""
    data = load_yaml(path) or {}
    loop = data.get("loop") if isinstance(data, Mapping) else None
    loop = loop if isinstance(loop, Mapping) else {}
    rate = loop.get("rate_hz", 100.0)
    phase = loop.get("phase_offset_s", 0.0007)
    for key, value in (("loop.rate_hz", rate), ("loop.phase_offset_s", phase)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ConfigError(key, f"expected a number >= 0, got {value!r}", os.fspath(path))
    if not rate > 0:
        raise ConfigError("loop.rate_hz", "expected a number > 0", os.fspath(path))
    return 1.0 / float(rate), float(phase)


class BenchPlant:
    """The simulated seat, its CAN sensor nodes and its rheostat controller, in real time.

    Args:
        sim: the ``hal.sim`` section (plant, rheostat, sensors, faults, excitation, seed).
        can: the ``hal.can`` section (the same one the daemon reads).
        serial: the ``hal.serial`` section, or None when the rheostat is on CAN.
        plant: :class:`PlantParams`.
        log: a structlog-style logger, or None.
        node_factory: builds the CAN node from ``(can, log)`` (default
            :class:`hal.can.node.SeatCanNode`).
    """

    def __init__(
        self,
        sim: Any,
        can: Any,
        serial: Any | None,
        plant: PlantParams,
        log: Any = None,
        node_factory: Any = None,
    ) -> None:
        self.sim = sim
        self.can = can
        self.serial = serial
        self.plant = plant
        self.log = log
        self._node_factory = node_factory
        self._lock = threading.Lock()
        self._wall = WallClock(spin_s=300e-6)
        self._clock = HeldClock(self._wall)
        self.seat: Any = None
        self.node: Any = None
        self.server: Any = None
        self.master: Any = None
        self.t_start_mono: float = math.nan
        self.commands = 0
        self.cycles = 0
        self.missed = 0
        self._cmd_rx = math.nan
        self._stop = threading.Event()
        self._record_file: Any = None
        self._writer: Any = None
        self._rows: list[tuple[Any, ...]] = []
        self.rows_written = 0
        self._requests_file: Any = None
        self._requests_writer: Any = None
        # appended by the server thread, emptied by the loop (deque: both ends are thread-safe)
        self._request_rows: deque[tuple[float, int, float]] = deque()
        # python-can stamps frames on the wall clock (time.time()); the record is monotonic
        self._mono_offset = 0.0

    # --- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        """Build the seat, open the CAN node, serve the rheostat; HalInitError on failure."""
        from hal.sim.backend import build_excitation, warm_kernels
        from hal.sim.seat import SimulatedSeat

        # Load (or compile) the plant and sensor kernels now, before the daemon can connect:
        # the first call costs 0.5 s from numba's cache and several seconds without it, which
        # would otherwise stall the first cycles after the first command (stale frames, serial
        # timeouts: the two-process test lost up to a third of its run that way).
        warm_kernels(self.sim, self.log)

        self.seat = SimulatedSeat(self.sim, build_excitation(self.sim), self._clock)
        self.seat.open()
        if not self.plant.wait_for_command:
            self.t_start_mono = self._clock.release()
        factory = self._node_factory
        if factory is None:
            from hal.can.node import SeatCanNode

            factory = SeatCanNode
        self.node = factory(self.can, self.log)
        self.node.open()
        try:
            if self.serial is not None:
                self._serve_serial()
            if self.plant.record_path:
                self._open_record(self.plant.record_path)
        except BaseException:
            self.close()
            raise

    def _serve_serial(self) -> None:
        from hal.serial.server import RheostatServer, byte_time_s, open_pty_pair

        url = self.serial.url
        if "://" in url:
            raise HalInitError(
                f"the bench serves the rheostat on a pty symlinked at hal.serial.url; "
                f"{url!r} is not a file system path"
            )
        self.master, slave = open_pty_pair(url)
        bt = byte_time_s(self.serial.baudrate) if self.plant.line_delay else None
        self.server = RheostatServer(
            self.master,
            self._set_angle,
            self._get_state,
            byte_time_s=bt,
            log=self.log,
            on_request=self._on_request,
            realtime_priority=self.plant.realtime_priority,
        )
        self.server.start()
        if self.log is not None:
            self.log.info("plant_serial", link=url, pty=slave, line_byte_time_s=bt)

    def _wait_taking_commands(self, deadline: float) -> float:
        """Until ``deadline`` (monotonic, s): wait on the bus and act on each rheostat command
        as it arrives; the last 0.3 ms as :class:`hal.base.WallClock` spins them. Returns the
        wake-up time."""
        import time

        wall = self._wall
        node = self.node
        spin = wall.spin_s
        self._mono_offset = time.time() - time.monotonic()
        while True:
            left = deadline - spin - wall.now()
            if left <= 0.0:
                break
            for cmd in node.wait_commands(left):
                now = wall.now()
                t_rx = cmd.t_rx - self._mono_offset
                if not now - 1.0 < t_rx <= now:  # not on the wall clock (some interfaces)
                    t_rx = now
                if math.isnan(self._cmd_rx):
                    self._cmd_rx = t_rx
                self._set_angle(cmd.angle_deg)
                if self._requests_file is not None:
                    self._request_rows.append((t_rx, cmd.counter, cmd.angle_deg))
        return wall.sleep_until(deadline)

    def _open_record(self, path: str) -> None:
        parent = os.path.dirname(os.path.abspath(path))
        os.makedirs(parent, exist_ok=True)
        self._record_file = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._record_file)
        self._writer.writerow(RECORD_COLUMNS)
        self._requests_file = open(  # noqa: SIM115
            requests_path(path) if self.serial is not None else can_commands_path(path),
            "w",
            newline="",
            encoding="utf-8",
        )
        self._requests_writer = csv.writer(self._requests_file)
        self._requests_writer.writerow(REQUEST_COLUMNS)

    def close(self) -> None:
        """Stop serving, flush the record, close the bus and the pty. Safe to call twice."""
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.master is not None:
            self.master.close()
            self.master = None
        self._flush_rows()
        if self._record_file is not None:
            self._record_file.close()
            self._record_file = None
        if self._requests_file is not None:
            self._requests_file.close()
            self._requests_file = None
        if self.node is not None:
            self.node.close()
            self.node = None
        if self.seat is not None:
            self.seat.close()

    def request_stop(self) -> None:
        """Stop the loop after the current period (safe from a signal handler)."""
        self._stop.set()

    # --- the rheostat (serial server thread or CAN) ------------------------------------------
    def _start_if_held(self) -> None:
        if not self._clock.running:
            self.t_start_mono = self._clock.release()
            if self.log is not None:
                self.log.info("plant_started", reason="first rheostat command")

    def _set_angle(self, angle_deg: float) -> None:
        with self._lock:
            self._start_if_held()
            self.seat.command_angle(angle_deg)
            self.commands += 1

    def _on_request(self, req: Any, t_rx: float) -> None:
        from hal.serial.protocol import Command

        if req.cmd == Command.SET_ANGLE:
            if math.isnan(self._cmd_rx):
                self._cmd_rx = t_rx
            if self._requests_file is not None:
                self._request_rows.append((t_rx, req.seq, req.angle_deg))

    def _stuck(self, plant_t: float) -> bool:
        f = self.sim.faults.rheostat_stuck
        return bool(f.enabled) and f.start_s <= plant_t < f.start_s + f.duration_s

    def _get_state(self) -> tuple[float, int]:
        """Measured angle (the shaft's true angle) and protocol Status bits."""
        from hal.serial.protocol import Status

        with self._lock:
            if self._clock.running:
                self.seat.sync()
            angle = self.seat.truth.angle_deg
            target = self.seat.commanded_angle_deg
            plant_t = self.seat.plant_time_s
        tol = self.plant.angle_tolerance_deg
        status = Status.MOVING if abs(target - angle) > tol else Status.REACHED
        if self._stuck(plant_t) and abs(target - angle) > tol:
            status = Status.STALLED
        top = self.sim.rheostat.angle_max_deg
        if angle <= 1e-9 or angle >= top - 1e-9:
            status |= Status.AT_LIMIT
        return angle, int(status)

    # --- the loop ---------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> dict[str, Any]:
        """Publish every period until ``duration_s`` of wall time or :meth:`request_stop`."""
        p = self.plant
        period = p.period_s
        wall = self._wall
        now = wall.now()
        k = math.floor((now - p.phase_s + p.lead_s) / period) + 1
        end = math.inf if duration_s is None else now + duration_s
        can_rheostat = self.serial is None
        deg_per_ohm = self.sim.rheostat.deg_per_ohm
        if p.realtime_priority > 0:
            from hal.serial.server import set_fifo

            set_fifo(p.realtime_priority, self.log, "plant")
        if self.log is not None:
            self.log.info("plant_loop_start", period_s=period, phase_s=p.phase_s, lead_s=p.lead_s)
        # The collector as in the daemon's loop: start-up objects frozen out of it (a full
        # collection over this process's ~66,000 objects after numba and cantools took 41 ms,
        # 0.01 ms after the freeze), automatic collections off (one would hold the frames and
        # the motor controller's serial replies), the young generations collected once a
        # second right after a publish, in the period's slack.
        gc.collect()
        gc.freeze()
        gc_was_on = gc.isenabled()
        gc.disable()
        per_second = max(1, round(1.0 / period))
        try:
            self._loop(k, end, can_rheostat, deg_per_ohm, per_second)
        finally:
            gc.unfreeze()
            if gc_was_on:
                gc.enable()
        return self.summary()

    def _loop(
        self, k: int, end: float, can_rheostat: bool, deg_per_ohm: float, per_second: int
    ) -> None:
        """:meth:`run`'s periods, from period ``k`` until ``end`` (wall time) or a stop."""
        p = self.plant
        period = p.period_s
        wall = self._wall
        pending: list[Any] | None = None
        while not self._stop.is_set():
            deadline = k * period + p.phase_s - p.lead_s
            if deadline >= end:
                break
            woke = (
                self._wait_taking_commands(deadline) if can_rheostat else wall.sleep_until(deadline)
            )
            missed = 0
            if woke - deadline >= period:
                missed = int((woke - deadline) // period)
                k += missed
                self.missed += missed
            # the previous row is complete once its period is over (its command has arrived)
            if pending is not None:
                pending[13] = self._cmd_rx
                self._rows.append(tuple(pending))
            with self._lock:
                sample = self.seat.read()
                truth = self.seat.truth
                angle_cmd = self.seat.commanded_angle_deg
                started = self._clock.running
                plant_t = self.seat.plant_time_s
            status = _CAN_NO_COMMAND if not started else _CAN_OK
            if started and self._stuck(plant_t) and abs(angle_cmd - truth.angle_deg) > 0.5:
                status = _CAN_MOTOR_FAULT
            if can_rheostat and self.node.command_state == E2E_INVALID:
                status = _CAN_NO_COMMAND  # two commanders: neither is followed
            frozen, silent = self._sensor_faults(sample)
            self._cmd_rx = math.nan
            self.node.publish(
                deflection_m=sample.deflection_m,
                seat_acc_mps2=sample.seat_acc_mps2,
                base_acc_mps2=sample.base_acc_mps2,
                current_a=sample.current_a,
                voltage_v=sample.voltage_v,
                rheostat_angle_deg=sample.rheostat_angle_deg,
                rheostat_status=status,
                preview=sample.preview,
                frozen=frozen,
                silent=silent,
            )
            t_pub = wall.now()
            self.cycles += 1
            if self._writer is not None:
                pending = [
                    plant_t if started else math.nan,
                    woke,
                    t_pub,
                    angle_cmd,
                    truth.angle_deg,
                    angle_cmd / deg_per_ohm,
                    truth.re_ohm,
                    truth.power,
                    truth.load_current,
                    truth.load_voltage,
                    sample.deflection_m,
                    sample.seat_acc_mps2,
                    sample.base_acc_mps2,
                    math.nan,
                    self.commands,
                    missed,
                ]
            # the previous period's row, formatted now that the frames are out (a batch of 100
            # formatted before the publish held the frames and the serial replies 3-6 ms once
            # a second); the file is flushed to the OS every _RECORD_BATCH rows
            self._flush_rows(to_os=self.cycles % _RECORD_BATCH == 0)
            if self.cycles % per_second == 0:
                gc.collect(1)
            k += 1
        if pending is not None:
            pending[13] = self._cmd_rx
            self._rows.append(tuple(pending))
        self._flush_rows()

    def _sensor_faults(self, sample: Any) -> tuple[list[str], list[str]]:
        return sensor_faults(sample, self.sim.faults)

    def _flush_rows(self, to_os: bool = True) -> None:
        """Write the queued record and request rows; ``to_os``: flush the files' buffers too."""
        if self._writer is not None and self._rows:
            self._writer.writerows(self._rows)
            if to_os:
                self._record_file.flush()
            self.rows_written += len(self._rows)
        self._rows.clear()
        if self._requests_writer is not None and self._request_rows:
            q = self._request_rows
            rows = [q.popleft() for _ in range(len(q))]
            self._requests_writer.writerows(rows)
            if to_os:
                self._requests_file.flush()

    def summary(self) -> dict[str, Any]:
        """Counts of the run (plain values)."""
        out: dict[str, Any] = {
            "cycles": self.cycles,
            "missed": self.missed,
            "commands": self.commands,
            "plant_time_s": round(self.seat.plant_time_s, 4) if self.seat is not None else 0.0,
            "t_start_mono_s": self.t_start_mono,
            "record_rows": self.rows_written,
            "end_stop_hits": self.seat.end_stop_hits if self.seat is not None else 0,
        }
        if self.server is not None:
            out["serial_requests"] = self.server.requests
            out["serial_replies"] = self.server.replies
            out["serial_rx_errors"] = self.server.rx_errors
        if self.node is not None:
            out["can_published"] = self.node.published
            out["can_send_failures"] = self.node.send_failures
            out["can_frames_frozen"] = self.node.frames_frozen
            out["can_frames_silent"] = self.node.frames_silent
            if self.serial is None:
                out["can_commands_refused"] = self.node.commands_refused
        return out


def sensor_faults(sample: Sample, faults: Any) -> tuple[list[str], list[str]]:
    """Channels whose simulated sensor is frozen, or lost this reading (dropout), now: a stale
    channel of a ``freeze`` or ``dropout`` fault of ``faults`` (``hal.sim.faults``; see
    hal.sim.sensors), and ``"preview"`` for the preview channel's. What
    :meth:`hal.can.node.SeatCanNode.publish` takes as ``frozen`` and ``silent``."""
    frozen: list[str] = []
    silent: list[str] = []
    stale = [CHANNELS[i] for i, h in enumerate(sample.health) if h == Health.STALE]
    if sample.preview is not None and sample.preview.health == Health.STALE:
        stale.append("preview")
    for name in stale:
        mode = getattr(faults, name).mode
        if mode == "freeze":
            frozen.append(name)
        elif mode == "dropout":
            silent.append(name)
    return frozen, silent


def load_plant(
    config_path: str | os.PathLike[str],
    record_path: str | None = None,
    log: Any = None,
    **plant_overrides: Any,
) -> BenchPlant:
    """A :class:`BenchPlant` from the daemon's config file (its ``hal`` sections and grid).

    Raises ConfigError for a bad file, and for one whose sensors are not on CAN or whose
    rheostat backend is not one the bench can serve (``serial`` or ``can``).
    """
    from hal.can.params import CanParams
    from hal.serial.params import SerialParams
    from hal.sim.params import SimSeatParams

    source = os.fspath(config_path)
    data = load_yaml(source) or {}
    hal = data.get("hal") if isinstance(data, Mapping) else None
    hal = hal if isinstance(hal, Mapping) else {}
    sensors, rheostat = hal.get("sensors", "sim"), hal.get("rheostat", "sim")
    if sensors != "can":  # a config the bench cannot serve: a config error (exit 78)
        raise ConfigError(
            "hal.sensors", f"the bench publishes the sensors on CAN; got {sensors!r}", source
        )
    if rheostat not in ("serial", "can"):
        raise ConfigError(
            "hal.rheostat",
            f"the bench serves the rheostat on serial or CAN; got {rheostat!r}",
            source,
        )
    sim = load_section(SimSeatParams, source, "hal.sim")
    can = load_section(CanParams, source, "hal.can")
    ser = load_section(SerialParams, source, "hal.serial") if rheostat == "serial" else None
    period, phase = daemon_grid(source)
    opts: dict[str, Any] = {"period_s": period, "phase_s": phase}
    if can.frame_driven:
        opts["lead_s"] = FRAME_DRIVEN_LEAD_S
    opts.update(plant_overrides)
    if record_path is not None:
        opts["record_path"] = record_path
    try:
        plant = PlantParams(**opts)
    except ValueError as exc:
        raise ConfigError("plant", str(exc), source) from None
    return BenchPlant(sim, can, ser, plant, log=log)


def run_plant(
    config_path: str | os.PathLike[str],
    duration_s: float | None = None,
    record_path: str | None = None,
    log: Any = None,
    **plant_overrides: Any,
) -> dict[str, Any]:
    """Run the plant until ``duration_s`` or SIGINT/SIGTERM; return its summary."""
    plant = load_plant(config_path, record_path, log, **plant_overrides)
    old: dict[int, Any] = {}
    old_switch = sys.getswitchinterval()
    # the serial server thread must get the GIL back quickly from the publishing loop
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, lambda _n, _f: plant.request_stop())
    try:
        plant.open()
        try:
            summary = plant.run(duration_s)
        finally:
            plant.close()
    finally:
        sys.setswitchinterval(old_switch)
        for s, h in old.items():
            signal.signal(s, h)
    if log is not None:
        log.info("plant_stop", **summary)
    return summary


class _PrintLog:
    """A tiny JSON-lines logger for ``python -m hal.sim.bench`` (no structlog needed)."""

    def _emit(self, level: str, event: str, **kw: Any) -> None:
        import json

        print(json.dumps({"event": event, "level": level, **kw}, default=str), file=sys.stderr)

    def info(self, event: str, **kw: Any) -> None:
        self._emit("info", event, **kw)

    def warning(self, event: str, **kw: Any) -> None:
        self._emit("warning", event, **kw)

    def error(self, event: str, **kw: Any) -> None:
        self._emit("error", event, **kw)


def _number(kind: type, lo: float, hi: float, what: str, above: bool = False) -> Any:
    """An argparse type: a finite ``kind`` (float or int) in [lo, hi] ((lo, hi] with ``above``)."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = math.nan
        low = value <= lo if above else value < lo
        if not math.isfinite(value) or low or value > hi:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


def add_plant_options(ap: argparse.ArgumentParser) -> None:
    """The plant process's options, for ``regenctl plant`` and ``python -m hal.sim.bench``."""
    ap.add_argument(
        "--config", metavar="FILE", required=True, help="the bench config (config/bench.yaml)"
    )
    ap.add_argument(
        "--duration",
        metavar="S",
        type=_number(float, 0.0, 30 * 86400.0, "seconds (a number > 0, at most 30 days)", True),
        default=None,
        help="run time, s (default: until SIGINT/SIGTERM)",
    )
    ap.add_argument(
        "--record",
        metavar="CSV",
        default=None,
        help="the plant's truth per period (and every serial command, in CSV.serial.csv)",
    )
    ap.add_argument(
        "--no-wait",
        action="store_true",
        help="start the seat at once, not at the first rheostat command",
    )
    ap.add_argument(
        "--lead-s",
        metavar="S",
        type=_number(float, 0.0, 1.0, "seconds (a number in [0, 1])"),
        default=None,
        help="publish this long before each of the daemon's deadlines (0.0006)",
    )
    ap.add_argument(
        "--no-line-delay", action="store_true", help="serial replies at once (no 8N1 line time)"
    )
    ap.add_argument(
        "--realtime-priority",
        metavar="N",
        type=_number(int, 0, 99, "a whole number in [0, 99]"),
        default=None,
        help="SCHED_FIFO priority of the plant's threads (needs CAP_SYS_NICE)",
    )


def plant_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """:class:`PlantParams` overrides from the options of :func:`add_plant_options`."""
    out: dict[str, Any] = {}
    if args.no_wait:
        out["wait_for_command"] = False
    if args.lead_s is not None:
        out["lead_s"] = args.lead_s
    if args.no_line_delay:
        out["line_delay"] = False
    if args.realtime_priority is not None:
        out["realtime_priority"] = args.realtime_priority
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hal.sim.bench --config FILE [--duration S] [--record CSV]``."""
    ap = argparse.ArgumentParser(
        prog="python -m hal.sim.bench", description=__doc__.splitlines()[0]
    )
    add_plant_options(ap)
    args = ap.parse_args(argv)
    log = _PrintLog()
    try:
        summary = run_plant(args.config, args.duration, args.record, log, **plant_overrides(args))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 78  # EX_CONFIG, as regenctl's commands
    except HalInitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3  # the hardware (a port or bus that cannot be opened), as regenctl's commands
    with contextlib.suppress(BrokenPipeError):
        print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
