"""The backend registry and the ``hal`` config section built from it."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from hal import registry
from hal.base import (
    DriveFeedbackSource,
    HalInitError,
    Health,
    RheostatDrive,
    Sample,
    SensorSource,
    VirtualClock,
)
from hal.config import HalConfig
from hal.params import ConfigError, build, check, live_keys, render, to_plain


def test_known_backends_are_listed_in_errors() -> None:
    with pytest.raises(HalInitError, match=r"unknown HAL backend 'vcan' \(known: sim, can, serial"):
        registry.entry("vcan")


def test_a_backend_that_lacks_a_role_is_refused() -> None:
    ctx = registry.BuildContext(VirtualClock())
    with pytest.raises(HalInitError, match="'serial' cannot provide sensors"):
        registry.create("sensors", "serial", None, ctx)


def test_loading_a_params_class_does_not_import_the_driver() -> None:
    code = (
        "import sys; from hal import registry; registry.params_class('sim');"
        "print('numba' in sys.modules, 'hal.sim.seat' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_the_sim_backend_serves_both_roles_with_one_seat() -> None:
    from hal.sim.params import SimSeatParams

    ctx = registry.BuildContext(VirtualClock())
    p = SimSeatParams()
    sensors = registry.create("sensors", "sim", p, ctx)
    drive = registry.create("rheostat", "sim", p, ctx)
    assert sensors is drive


def test_hal_section_takes_each_backend_section_and_defaults_the_chosen_ones() -> None:
    cfg = build(HalConfig, {"sensors": "sim", "rheostat": "sim", "sim": {"seed": 7}}, "hal")
    assert cfg.backends == ("sim",)
    assert cfg.sim.seed == 7
    assert to_plain(cfg)["sim"]["seed"] == 7
    assert "  seed: 7" in render(cfg)
    assert check(cfg) == cfg
    default = build(HalConfig, None, "hal")
    assert default.sim.plant == "integrated"


def test_hal_section_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"hal.sim.seed: -1 is below the minimum 0"):
        build(HalConfig, {"sim": {"seed": -1}}, "hal")
    with pytest.raises(ConfigError, match=r"hal.sensors: expected a backend name"):
        build(HalConfig, {"sensors": 3}, "hal")
    with pytest.raises(ConfigError, match=r"hal: expected a mapping"):
        build(HalConfig, [1], "hal")


def test_live_keys_come_from_the_declarations() -> None:
    from regenctl.runtime.config import Config

    keys = live_keys(Config())
    assert "control.gains" in keys and "control.fail_safe_ohm" in keys
    assert "loop.rate_hz" not in keys


class _Drive(RheostatDrive):
    def __init__(self, feedback: tuple[float, Health]) -> None:
        self._fb = feedback

    def command_angle(self, angle_deg: float) -> None:
        pass

    def feedback(self) -> tuple[float, Health]:
        return self._fb


class _Sensors(SensorSource):
    def read(self) -> Sample:
        health = (Health.OK,) * 5 + (Health.MISSING,)
        return Sample(0.0, 0.01, 0.1, 0.2, 0.3, 0.4, math.nan, health)


def test_the_drive_feedback_fills_the_rheostat_angle_channel() -> None:
    s = DriveFeedbackSource(_Sensors(), _Drive((42.0, Health.OK))).read()
    assert s.rheostat_angle_deg == 42.0
    assert s.channel_health("rheostat_angle") == Health.OK
    assert s.deflection_m == 0.01
    kept = DriveFeedbackSource(_Sensors(), _Drive((math.nan, Health.MISSING))).read()
    assert kept.channel_health("rheostat_angle") == Health.MISSING
