"""The daemon's configuration: one YAML file, validated against the parameter dataclasses.

Layout of a file (every section optional; see ``config/sim.yaml`` and ``regenctl check-config``)::

    loop:       rate, time-grid phase, wake-up spin, real-time setup (priority, CPU, memory
                lock), fault/stats intervals, the faults the loop detects (``loop.detect``)
    control:    law (live) and each law's parameters as its module declares them (control.gains,
                control.skyhook_c_ns_m, control.fixed_ohm, control.lq; live), fail-safe
                resistance, rheostat limits as the controller knows them, the controller's seat
                model (Table 2) and the estimator
    hal:        which backend serves the sensors and which the rheostat, and each backend's own
                section (``sim``: plant, rheostat, sensors, faults and floor excitation; ``can``;
                ``serial``), see :mod:`hal.config` and :mod:`hal.registry`
    telemetry:  CSV path, rotation, flush interval, batch size
    logging:    level, format, destination
    daemon:     status socket, watchdog (``regenctl.runtime.service.daemon``)
    view:       the live view, a Foxglove WebSocket server (``regenctl.runtime.view``; off)

Every key has a type, unit, default, bounds and a description, declared once next to the code
that uses it (``hal.params.param``); unknown keys are rejected; an error names the file, the key
and what is wrong, e.g. ``config/sim.yaml: control.gains: expected 2 numbers, got 3``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
from dataclasses import dataclass

from hal.config import HalConfig
from hal.params import ConfigError, build, live_keys, load_yaml, param, render, section, to_plain
from regenctl.runtime.control import laws
from regenctl.runtime.control.controller import EndStopParams
from regenctl.runtime.control.estimator import EstimatorParams
from regenctl.runtime.control.mapping import MAPPING_RULES
from regenctl.runtime.control.model import SeatModel
from regenctl.runtime.telemetry.writer import TelemetryConfig
from regenctl.runtime.view import ViewConfig

__all__ = [
    "Config",
    "ConfigError",
    "ControlConfig",
    "HalConfig",
    "LoggingConfig",
    "LoopConfig",
    "RheostatConfig",
    "check_paths",
    "live_keys",
    "load_config",
    "parse_config",
    "render",
    "to_plain",
]


@dataclass(frozen=True)
class DetectConfig:
    """Faults the loop detects itself (``regenctl.runtime.loop.FaultDetection``); 0 switches one
    off."""

    stuck_cycles: int = param(
        50,
        lo=0,
        hi=100000,
        live=True,
        doc="a channel reporting OK with a bit-identical value this many cycles is frozen",
    )
    tracking_tol_deg: float = param(
        3.0,
        unit="deg",
        lo=0.0,
        hi=360.0,
        live=True,
        doc="largest |measured - commanded| rheostat angle; keep it below one rate-limit step",
    )
    tracking_cycles: int = param(
        5, lo=1, hi=100000, live=True, doc="cycles the angle error lasts before it is a fault"
    )
    storm_window_cycles: int = param(
        100, lo=0, hi=100000, live=True, doc="cycles over which overruns are counted"
    )
    storm_overruns: int = param(
        10, lo=1, hi=100000, live=True, doc="overrun cycles in the window that make a storm"
    )


@dataclass(frozen=True)
class LoopConfig:
    """The fixed-rate cycle."""

    rate_hz: float = param(
        100.0,
        unit="Hz",
        lo=1.0,
        hi=1000.0,
        doc="control rate; the rheostat motor's rotation rate is why the paper uses 100 Hz",
    )
    phase_offset_s: float = param(
        0.0007,
        unit="s",
        lo=0.0,
        hi=1.0,
        doc="offset of the deadline grid from whole periods (keeps off the 4 ms scheduler tick)",
    )
    spin_s: float = param(
        300e-6,
        unit="s",
        lo=0.0,
        hi=0.005,
        doc="sleep to deadline minus this, then spin (cuts wake-up lateness to ~1 us)",
    )
    realtime_priority: int = param(
        0, lo=0, hi=99, doc="SCHED_FIFO priority of the control thread; 0 keeps normal scheduling"
    )
    cpu: int = param(
        -1, lo=-1, hi=4095, doc="CPU the daemon is pinned to (sched_setaffinity); -1 = any"
    )
    lock_memory: bool = param(True, doc="mlockall: keep the daemon's pages in RAM (no page faults)")
    fault_log_interval_s: float = param(
        5.0, unit="s", lo=0.1, hi=3600.0, doc="an ongoing fault is logged at most this often"
    )
    stats_interval_s: float = param(
        1.0, unit="s", lo=0.0, hi=3600.0, doc="stats line period; 0 disables it"
    )
    detect: DetectConfig = section(DetectConfig, doc="faults the loop detects itself")


@dataclass(frozen=True)
class RheostatConfig:
    """The rheostat as the controller knows it (the simulated one has its own, in hal.sim)."""

    deg_per_ohm: float = param(2.0, unit="deg/Ohm", lo=0.01, hi=100.0, doc="rotation per Ohm")
    rate_limit_deg_s: float = param(
        1500.0,
        unit="deg/s",
        lo=1.0,
        hi=1e5,
        live=True,
        doc="rotation-rate limit of the rheostat motor; commands are rate-limited to it "
        "(1500: the rate at which Fig. 15 holds, docs/evaluation.md; 600 is the slow case)",
    )


def _control_post_init(self: ControlConfig) -> None:
    lo, hi = self.model.r_min, self.model.r_max
    if not lo <= self.fail_safe_ohm <= hi:
        raise ValueError(
            f"fail_safe_ohm: {self.fail_safe_ohm:g} Ohm is outside the model's resistance "
            f"range [{lo:g}, {hi:g}] Ohm (control.model.r_min / r_max)"
        )
    laws.check_config(self)


def _control_config() -> type:
    """``control``: what decides. Its keys: the law (``control.law``, one of the registry's),
    the mapping, each law's own parameters as the law declares them (flat, like
    ``control.gains``, or a section, like ``control.lq``; :mod:`regenctl.runtime.control.laws`),
    the fail-safe, and the model behind the mapping."""
    head = [
        ("law", str, param("hinf", choices=laws.names(), live=True, doc=laws.law_doc())),
        (
            "mapping",
            str,
            param(
                "closest",
                choices=MAPPING_RULES,
                doc="force to resistance: closest (the Re in range whose force is closest to u) "
                "or paper (Eq. 23 as written)",
            ),
        ),
    ]
    fail_safe = (
        "fail_safe_ohm",
        float,
        param(
            5.0,
            unit="Ohm",
            lo=0.0,
            hi=50.0,
            live=True,
            doc="resistance commanded on any fault (5 Ohm: about 450 N s/m, damping ratio ~0.35)",
        ),
    )
    tail = [
        ("rheostat", RheostatConfig, section(RheostatConfig, doc="rheostat limits")),
        ("end_stop", EndStopParams, section(EndStopParams, doc="end-stop protection")),
        (
            "model",
            SeatModel,
            section(SeatModel, doc="controller's seat model, Table 2 (Eq. 11-12)"),
        ),
        ("estimator", EstimatorParams, section(EstimatorParams, doc="state estimator")),
    ]
    own = frozenset(name for name, _type, _field in (*head, fail_safe, *tail))
    flat, sections = laws.config_fields(reserved=own)  # in the order check-config prints them
    fields = [*head, *flat, fail_safe, *sections, *tail]
    cls = dataclasses.make_dataclass(
        "ControlConfig",
        fields,
        frozen=True,
        namespace={"__post_init__": _control_post_init},
    )
    cls.__module__ = __name__
    cls.__doc__ = (
        "What decides: the law and its parameters, the fail-safe, the model behind "
        "the mapping (the laws' keys come from their own modules: regenctl.runtime.control.laws)."
    )
    return cls


#: The ``control`` section. Made from the law registry (:func:`_control_config`), so a law's
#: keys are declared once, in the law's module; its fields are the same as a written dataclass's.
ControlConfig = _control_config()


@dataclass(frozen=True)
class LoggingConfig:
    """Event log (structlog). 100 Hz data goes to telemetry, not here."""

    level: str = param("info", choices=("debug", "info", "warning", "error"), live=True)
    format: str = param("json", choices=("json", "console"), doc="JSON lines or human-readable")
    path: str = param("", doc="log file; empty means standard error")


@dataclass(frozen=True)
class DaemonConfig:
    """The service around the loop (``regenctl.runtime.service.daemon``)."""

    status_socket: str = param(
        "",
        doc="Unix socket of `regenctl status`; empty: status.sock in $RUNTIME_DIRECTORY "
        "(systemd), else in $XDG_RUNTIME_DIR/regenctl, else /tmp/regenctl-<uid>",
    )
    status_max_clients: int = param(
        8, lo=0, hi=256, doc="status connections served at once (0: no status socket)"
    )
    watchdog: bool = param(True, doc="send WATCHDOG=1 when systemd asks for it (WatchdogSec=)")
    device_retry_max_s: float = param(
        10.0,
        lo=0.0,
        hi=3600.0,
        unit="s",
        doc="a device missing at start (CAN interface, serial port) is tried again after 0.5 s, "
        "doubling up to this; 0: no wait, the daemon exits at once (status 3)",
    )


@dataclass(frozen=True)
class Config:
    """The whole configuration."""

    loop: LoopConfig = section(LoopConfig)
    control: ControlConfig = section(ControlConfig)
    hal: HalConfig = section(HalConfig)
    telemetry: TelemetryConfig = section(TelemetryConfig)
    logging: LoggingConfig = section(LoggingConfig)
    daemon: DaemonConfig = section(DaemonConfig)
    view: ViewConfig = section(ViewConfig, doc="live view for the Foxglove app (off by default)")

    @property
    def period_s(self) -> float:
        """Control period, s."""
        return 1.0 / self.loop.rate_hz

    def warnings(self) -> list[str]:
        """Settings that are valid alone but disagree with each other.

        The controller's view of the seat (``control``) and the simulated seat (``hal.sim``)
        are separate on purpose (a model error can be studied that way), but a difference is
        usually a slip, so every one is reported: the CLI prints them, the daemon logs them.
        """
        out: list[str] = []
        compiled = laws.kind(self.control.law).compiled
        if compiled and importlib.util.find_spec(compiled) is None:
            out.append(
                f"control.law is {self.control.law} but its compiled part ({compiled}) is not "
                "built: the law runs in numpy, 3-5 times slower (pip install the project, or "
                "`make ext` in a source tree; docs/performance.md)"
            )
        if "sim" not in self.hal.backends:
            return out
        sim, ctl = self.hal.sim, self.control
        if ctl.law == "preview" and self.hal.sensors == "sim" and not sim.preview.enabled:
            out.append(
                "control.law is preview but hal.sim.preview.enabled is false: the simulated "
                "seat gives no preview, so the law runs as the plan law"
            )
        pairs = [
            (
                "control.rheostat.deg_per_ohm",
                ctl.rheostat.deg_per_ohm,
                "hal.sim.rheostat.deg_per_ohm",
                sim.rheostat.deg_per_ohm,
            ),
            (
                "control.rheostat.rate_limit_deg_s",
                ctl.rheostat.rate_limit_deg_s,
                "hal.sim.rheostat.rate_limit_deg_s",
                sim.rheostat.rate_limit_deg_s,
            ),
            (
                "control.model.r_min",
                ctl.model.r_min,
                "hal.sim.rheostat.r_min_ohm",
                sim.rheostat.r_min_ohm,
            ),
            (
                "control.model.r_max",
                ctl.model.r_max,
                "hal.sim.rheostat.r_max_ohm",
                sim.rheostat.r_max_ohm,
            ),
            (
                "control.model.mass_kg",
                ctl.model.mass_kg,
                f"hal.sim.{sim.plant}.mass_kg",
                getattr(sim, sim.plant).mass_kg,
            ),
        ]
        for a_key, a, b_key, b in pairs:
            if abs(a - b) > 1e-9 * max(1.0, abs(a), abs(b)):
                out.append(
                    f"{a_key} = {a:g} but {b_key} = {b:g} (controller and simulated seat disagree)"
                )
        return out


def parse_config(data: object, source: str = "") -> Config:
    """Build a :class:`Config` from a parsed YAML document (a mapping or None)."""
    try:
        return build(Config, data)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise exc.with_source(source) from None


def load_config(path: str | os.PathLike[str] | None) -> Config:
    """Read and validate a YAML config file; ``None`` gives the defaults.

    Raises ConfigError (``<file>: <key>: <what is wrong>``) on any problem, including a missing
    file or invalid YAML.
    """
    if path is None:
        return Config()
    source = os.fspath(path)
    return parse_config(load_yaml(source), source)


def check_paths(cfg: Config, source: str = "", telemetry_path: str | None = None) -> None:
    """Raise ConfigError (``<file>: <key>: <what>``) when a file the daemon writes is unusable.

    The telemetry CSV (when enabled; ``telemetry_path`` is a command-line override, ``""``
    disabling it) and the log file (when set) must be regular files that can be created or
    appended to: a directory, a FIFO or device, a link, a parent that is a file, a directory
    another user could control (:mod:`hal.files`), or a place this process cannot write is
    refused here, for the telemetry file's rotated copies and lock too, so ``check-config`` and
    ``run`` agree (relative paths are taken from the current directory, as the daemon would).
    Nothing is created. A replay floor record the simulated seat would read at start-up is read
    and checked too.
    """
    from regenctl.runtime.telemetry.writer import check_telemetry_path, check_writable_file

    checks: list[tuple[str, str]] = []
    if telemetry_path is not None:
        if telemetry_path:
            checks.append(("--telemetry", telemetry_path))
    elif cfg.telemetry.enabled:
        checks.append(("telemetry.path", cfg.telemetry.path))
    if cfg.logging.path:
        checks.append(("logging.path", cfg.logging.path))
    for key, path in checks:
        try:
            if key == "logging.path":
                check_writable_file(path, "the path")
            else:  # the file, its rotated copies and its lock (hal.files' rules)
                check_telemetry_path(path, cfg.telemetry.keep)
        except OSError as exc:
            what = exc.strerror or str(exc)
            if exc.filename and os.fspath(exc.filename) != path:  # a directory or sibling
                what = f"{exc.filename}: {what}"
            raise ConfigError(
                key, f"{path!r}: {what}", source if key != "--telemetry" else ""
            ) from None
    if cfg.view.enabled:
        import importlib.util

        if importlib.util.find_spec("foxglove") is None:
            raise ConfigError(
                "view.enabled",
                "the live view needs the Foxglove SDK: pip install 'regenctl[view]'",
                source,
            )
    hal = cfg.hal
    if "sim" in (hal.sensors, hal.rheostat) and hal.sim.excitation.kind == "replay":
        from hal.sim.excitation import ReplayError, ReplayExcitation

        try:  # the floor record is read at start-up: read it now, so check-config agrees
            ReplayExcitation.read_csv(hal.sim.excitation.replay)
        except ReplayError as exc:
            what = str(exc).removeprefix("replay: ")
            raise ConfigError("hal.sim.excitation.replay.path", what, source) from None
