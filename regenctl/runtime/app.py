"""Composition root: builds the HAL, the controller and the loop from a :class:`Config`.

The HAL comes from :mod:`hal.registry`: ``hal.sensors`` and ``hal.rheostat`` name the backends
(``sim``, ``can``, ``serial``, ...), each built from its own section; this module is typed to the
interfaces of :mod:`hal.base` and names no backend. The CLI calls these; tests and tools may
too. Two ways to run the same loop:

* :func:`run_realtime`: wall clock, the daemon (``regenctl run``); the service concerns (signals,
  sd_notify and watchdog, SIGHUP reload, status socket, real-time setup) are
  :mod:`regenctl.runtime.service.daemon`'s, which this module composes with the loop.
* :func:`simulate`: virtual clock, as fast as it goes, with the simulated seat recording its true
  state at the plant's internal rate for evaluation (``regenctl simulate``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from hal import registry
from hal.base import (
    Clock,
    DriveFeedbackSource,
    RheostatDrive,
    SensorSource,
    VirtualClock,
    WallClock,
)
from hal.params import to_plain
from regenctl.runtime.config import Config
from regenctl.runtime.control import laws
from regenctl.runtime.control.controller import Controller
from regenctl.runtime.control.laws import Law
from regenctl.runtime.loop import ControlLoop, FaultDetection, LiveChange, LoopResult
from regenctl.runtime.telemetry.writer import TelemetryWriter, replace_path

#: Length of a simulation whose excitation is endless (random road, sine), s.
DEFAULT_SIM_DURATION_S = 60.0


def build_law(cfg: Config, spec: str | None = None) -> Law:
    """The law from the config (``control.law`` and its keys), or from a command-line ``spec``
    (``hinf``, ``fixed:10``, ...) checked against the bounds of the keys it stands for.

    Raises ValueError for a spec that does not parse or is out of bounds
    (:func:`regenctl.runtime.control.laws.from_spec`).
    """
    c = cfg.control
    if spec:
        return laws.from_spec(spec, c.model, cfg.period_s)
    return laws.from_config(c, cfg.period_s)


def build_controller(cfg: Config, law: Law) -> Controller:
    """The per-cycle decision pipeline (estimate -> law -> map -> rate-limited angle)."""
    c = cfg.control
    return Controller(
        law=law,
        model=c.model,
        estimator_params=c.estimator,
        period_s=cfg.period_s,
        rheostat_rate_limit_deg_s=c.rheostat.rate_limit_deg_s,
        deg_per_ohm=c.rheostat.deg_per_ohm,
        fail_safe_ohm=c.fail_safe_ohm,
        end_stop=c.end_stop,
        mapping_rule=c.mapping,
    )


def build_detection(cfg: Config, realtime: bool) -> FaultDetection:
    """The loop's own fault detection from ``loop.detect`` (overrun storms on a wall clock only:
    in virtual time an overrun is the host's, not the seat's)."""
    d = cfg.loop.detect
    return FaultDetection(
        stuck_cycles=d.stuck_cycles,
        tracking_tol_deg=d.tracking_tol_deg,
        tracking_cycles=d.tracking_cycles,
        storm_window=d.storm_window_cycles if realtime else 0,
        storm_overruns=d.storm_overruns,
    )


def build_live_change(cfg: Config, done: Any = None) -> LiveChange:
    """Every live key of ``cfg`` (:func:`hal.params.live_keys`) as one :class:`LiveChange`:
    the law with its gains, the fail-safe resistance, end-stop protection, the rheostat's rate
    limit, fault detection
    (the log level is the caller's: ``done`` may set it)."""
    return LiveChange(
        law=build_law(cfg),
        fail_safe_ohm=cfg.control.fail_safe_ohm,
        end_stop=cfg.control.end_stop,
        rate_limit_deg_s=cfg.control.rheostat.rate_limit_deg_s,
        detection=build_detection(cfg, realtime=True),
        done=done,
    )


def build_hal(
    cfg: Config,
    clock: Clock,
    *,
    log: Any = None,
    record_truth: bool = False,
    options: dict[str, Any] | None = None,
) -> tuple[SensorSource, RheostatDrive]:
    """The sensor source and the rheostat drive the config names (``hal.sensors``,
    ``hal.rheostat``), each from its backend's section; not opened yet.

    Where they are different devices, the sensor source is wrapped so that the drive's own
    measured angle (:meth:`hal.base.RheostatDrive.feedback`) fills the ``rheostat_angle``
    channel. ``options`` go to the backends (see :class:`hal.registry.BuildContext`).
    """
    hal = cfg.hal
    ctx = registry.BuildContext(
        clock, cfg.period_s, log=log, record_truth=record_truth, options=dict(options or {})
    )
    sensors = registry.create("sensors", hal.sensors, hal.section(hal.sensors), ctx)
    drive = registry.create("rheostat", hal.rheostat, hal.section(hal.rheostat), ctx)
    if drive is not sensors:
        sensors = DriveFeedbackSource(sensors, drive)  # type: ignore[arg-type]
    return sensors, drive  # type: ignore[return-value]


@contextmanager
def _opened(*devices: Any, open_device: Callable[[Any], None] | None = None) -> Iterator[list]:
    """Open ``devices`` in order (``open_device(d)``, default ``d.open()``); yield the list of
    those opened; close them in reverse order, also when an open or the run raised (a stop
    signal during start-up raises wherever the main thread is)."""
    opened: list[Any] = []
    try:
        for d in devices:
            if d not in opened:
                if open_device is None:
                    d.open()
                else:
                    open_device(d)
                opened.append(d)
        yield opened
    finally:
        for d in reversed(opened):
            d.close()


def build_loop(
    cfg: Config,
    sensors: SensorSource,
    drive: RheostatDrive,
    controller: Controller,
    clock: Clock,
    telemetry: TelemetryWriter | None,
    log: Any,
    realtime: bool,
    progress: Any = None,
    detection: FaultDetection | None = None,
) -> ControlLoop:
    """The cycle around the HAL; in virtual time without grid phase and stats line. In real
    time a sensor source with a waker of its own (``wait_until``: the CAN backend's
    frame-driven cycle) is the wait stage's.

    ``detection`` replaces the config's (:func:`build_detection`): the fault campaign counts
    overrun storms in virtual time too."""
    return ControlLoop(
        sensors,
        drive,
        controller,
        clock,
        cfg.period_s,
        telemetry=telemetry,
        log=log,
        phase_offset_s=cfg.loop.phase_offset_s if realtime else 0.0,
        fault_log_interval_s=cfg.loop.fault_log_interval_s,
        stats_interval_s=cfg.loop.stats_interval_s if realtime else 0.0,
        progress=progress,
        detection=detection if detection is not None else build_detection(cfg, realtime),
        wait_until=sensor_waker(sensors) if realtime else None,
    )


def sensor_waker(sensors: SensorSource) -> Callable[[float], float] | None:
    """The sensors' own ``wait_until(deadline_s) -> woke_s``, if they have one (through the
    drive-feedback wrapper of a split HAL), for a cycle that starts when its input is in."""
    inner = sensors.sensors if isinstance(sensors, DriveFeedbackSource) else sensors
    waker = getattr(inner, "wait_until", None)
    return waker if callable(waker) else None


def execute(
    loop: ControlLoop,
    telemetry: TelemetryWriter | None,
    duration_s: float | None,
    open_device: Callable[[Any], None] | None = None,
    devices: tuple[Any, ...] | None = None,
    log: Any = None,
) -> LoopResult:
    """Open the HAL and telemetry, run the loop, close both (also on error); count rows.

    However the run ends (its duration, a stop request, an exception, a stop signal while the
    telemetry opens), the rheostat is left at the fail-safe resistance before the devices close
    (:meth:`ControlLoop.park`), once it was opened. ``open_device`` opens each device (the
    daemon's waits for a missing one). ``devices`` are what is opened and closed, each once
    (default: the loop's sensors and drive; a caller that wrapped them passes the devices
    :func:`build_hal` gave). With ``log``, the opened telemetry is logged (``telemetry_opened``:
    its path, and ``previous_run``: where the run found at the path was rotated to, or None), so
    the journal says where the run before a restart is.
    """
    if devices is None:
        devices = (loop.sensors, loop.rheostat)
    with _opened(*devices, open_device=open_device):
        try:
            if telemetry is not None:
                telemetry.open()
                if log is not None:
                    prev = telemetry.previous_run
                    log.info(
                        "telemetry_opened",
                        path=str(telemetry.path),
                        previous_run=str(prev) if prev is not None else None,
                    )
            result = loop.run(duration_s)
        finally:
            loop.park()
            if telemetry is not None:
                telemetry.close()
    if telemetry is not None:
        result.telemetry_rows = telemetry.rows_written
        result.telemetry_rows_lost = telemetry.rows_dropped + telemetry.rows_rejected
    return result


def set_log_level(level: str) -> None:
    """Change the event log's level on the fly (``logging.level`` is live)."""
    import structlog

    from regenctl.runtime.log import _LEVELS

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(_LEVELS[level]))


def run_realtime(
    cfg: Config,
    log: Any,
    duration_s: float | None = None,
    telemetry_path: str | None = None,
    controller_spec: str | None = None,
    config_path: str | None = None,
    view: bool = False,
) -> LoopResult:
    """Run the daemon on the wall clock until ``duration_s`` or SIGINT/SIGTERM.

    The loop is built here; :class:`regenctl.runtime.service.daemon.Daemon` adds sd_notify, the
    watchdog, the SIGHUP reload of ``config_path``, the status socket and the real-time setup
    around it. With ``view.enabled`` (or ``view=True``: ``regenctl run --view``) the live view
    (:class:`regenctl.runtime.view.LiveView`) takes the loop's rows through its ``after_row``
    hand-off; a view that cannot start is logged (``view_failed``) and the run goes on without it.
    """
    from regenctl.runtime.config import load_config
    from regenctl.runtime.service.daemon import Daemon

    clock = WallClock(spin_s=cfg.loop.spin_s)
    sensors, drive = build_hal(cfg, clock, log=log)
    law = build_law(cfg, controller_spec)
    controller = build_controller(cfg, law)
    tcfg = replace_path(cfg.telemetry, telemetry_path)
    telemetry = TelemetryWriter(tcfg) if tcfg.enabled else None
    loop = build_loop(cfg, sensors, drive, controller, clock, telemetry, log, realtime=True)
    daemon = Daemon(
        cfg,
        loop,
        log,
        config_path=config_path,
        load=load_config,
        make_change=build_live_change,
        set_log_level=set_log_level,
        law_spec=law.spec(),
    )
    log.info(
        "start",
        mode="realtime",
        sensors=cfg.hal.sensors,
        rheostat=cfg.hal.rheostat,
        law=law.spec(),
        rate_hz=cfg.loop.rate_hz,
        telemetry=str(telemetry.path) if telemetry else None,
        config=config_path,
        pid=os.getpid(),
    )
    log.info("config", **to_plain(cfg))
    for text in cfg.warnings():
        log.warning("config_warning", detail=text)
    live = _start_view(cfg, view, daemon, loop, log)  # before the first cycle's SCHED_FIFO
    try:
        with daemon.attached():
            result = execute(loop, telemetry, duration_s, open_device=daemon.open_device, log=log)
    finally:
        if live is not None:
            loop.after_row = None
            live.stop()
    if telemetry is not None and telemetry.error is not None:
        log.error("telemetry_error", error=str(telemetry.error))
    return result


def _start_view(cfg: Config, view: bool, daemon: Any, loop: ControlLoop, log: Any) -> Any:
    """The live view of ``cfg.view`` (enabled by it or by ``view``), started and fed by the
    loop's ``after_row``; None when off or when it cannot start (logged as ``view_failed``)."""
    if not (view or cfg.view.enabled):
        return None
    from regenctl.runtime.view import LiveView, ViewError

    live = LiveView(dataclasses.replace(cfg.view, enabled=True), daemon.status_doc, log)
    try:
        live.start()
    except ViewError as exc:
        log.error("view_failed", error=str(exc), detail="the run goes on without the live view")
        return None
    loop.after_row = live.offer
    return live


@dataclass
class SimulationResult:
    """A virtual-time run: the loop's figures and the seat's true record."""

    loop: LoopResult
    truth: dict[str, Any]
    end_stop_hits: int
    law: str
    #: the sink given as ``simulate(stream_truth=...)``, after the run (``truth`` is then empty)
    truth_stream: Any = None


def simulate(
    cfg: Config,
    log: Any = None,
    duration_s: float | None = None,
    excitation: Any = None,
    controller_spec: str | None = None,
    telemetry_path: str | None = None,
    progress: Any = None,
    stream_truth: Callable[[Any], None] | None = None,
) -> SimulationResult:
    """Run the same loop in virtual time on the simulated seat; record the seat's truth.

    With a ``stream_truth`` sink the true record is not kept: the sink takes it block by block
    (:meth:`hal.sim.seat.SimulatedSeat.stream_truth`; the studies' ``TruthAccumulator`` computes
    the run's figures on the fly), so memory stays flat over hours of simulated time (the whole
    record is 150 kB per simulated second); it comes back as ``result.truth_stream``.

    The seat is the config's ``hal.sim`` section, whatever backends the daemon would use (a
    bench config simulates the seat its plant process would run). ``excitation`` (excitation
    parameters, e.g. from ``parse_scenario``) replaces the section's.

    ``duration_s`` defaults to the excitation's natural length (sweep 40 s) or 60 s.
    Telemetry is written only when ``telemetry_path`` is given. ``progress(done_s, total_s)``
    is called every 10 s of simulated time.
    """
    clock = VirtualClock()
    cfg = dataclasses.replace(cfg, hal=dataclasses.replace(cfg.hal, sensors="sim", rheostat="sim"))
    sensors, drive = build_hal(
        cfg, clock, log=log, record_truth=True, options={"sim.excitation": excitation}
    )
    seat: Any = drive  # the simulated seat: its truth record and end-stop count
    stream = stream_truth
    if stream is not None:
        seat.stream_truth(stream)
    if duration_s is None:
        natural = seat.excitation_duration_s
        duration_s = float(natural) if natural else DEFAULT_SIM_DURATION_S
    law = build_law(cfg, controller_spec)
    controller = build_controller(cfg, law)
    telemetry = None
    if telemetry_path:
        telemetry = TelemetryWriter(replace_path(cfg.telemetry, telemetry_path))
    loop = build_loop(
        cfg, sensors, drive, controller, clock, telemetry, log, realtime=False, progress=progress
    )
    result = execute(loop, telemetry, duration_s)
    return SimulationResult(
        loop=result,
        truth={} if stream is not None else seat.truth_record(),
        end_stop_hits=seat.end_stop_hits,
        law=law.spec(),
        truth_stream=stream,
    )


def with_overrides(cfg: Config, plant: str | None = None, seed: int | None = None) -> Config:
    """``cfg`` with the simulated plant kind and/or seed replaced."""
    sim = cfg.hal.sim
    if plant is not None:
        sim = dataclasses.replace(sim, plant=plant)
    if seed is not None:
        sim = dataclasses.replace(sim, seed=seed)
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim))
