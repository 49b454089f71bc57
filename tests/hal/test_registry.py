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
from tests.conftest import GOOD_PLUGIN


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


# --- plugins (the regenctl.hal_backends entry points of installed distributions) ---------------

_PARAMS_OK = """
from dataclasses import dataclass
@dataclass(frozen=True)
class P:
    x: float = 1.0
"""

#: How a plugin can be broken: (entry point value, its modules, what the error says).
BROKEN = {
    "raises_at_import": (
        "bp_raise:P bp_raise:create",
        {"bp_raise": "raise RuntimeError('no licence file')\n"},
        "cannot import bp_raise: RuntimeError: no licence file",
    ),
    "syntax_error": (
        "bp_syntax:P bp_syntax:create",
        {"bp_syntax": "def broken(:\n"},
        "cannot import bp_syntax: SyntaxError: ",
    ),
    "missing_attribute": (
        "bp_attr:Params bp_attr:create",
        {"bp_attr": _PARAMS_OK},
        "module bp_attr has no attribute 'Params'",
    ),
    "params_not_a_dataclass": (
        "bp_nodc:P bp_nodc:create",
        {"bp_nodc": "class P:\n    x = 1.0\n"},
        "not a dataclass",
    ),
    "params_without_defaults": (
        "bp_nodef:P bp_nodef:create",
        {"bp_nodef": _PARAMS_OK.replace("x: float = 1.0", "x: float")},
        "the params' defaults do not build: TypeError",
    ),
    "malformed_entry_point": ("bp_bad", {}, "the entry point's value must be"),
    "exits_at_import": (
        "bp_exit:P bp_exit:create",
        {"bp_exit": "import sys\nsys.exit(0)\n"},
        "cannot import bp_exit: SystemExit: 0",
    ),
}


@pytest.mark.parametrize("kind", sorted(BROKEN))
def test_a_broken_plugin_is_one_plugin_error_naming_it(hal_plugin, kind) -> None:
    value, modules, what = BROKEN[kind]
    hal_plugin("broken", value, **modules)
    assert registry.known("broken")  # listed without importing anything of it
    with pytest.raises(registry.PluginError) as info:
        registry.params_class("broken")
    text = str(info.value)
    assert text.startswith("HAL plugin 'broken' (") and what in text, text
    assert "entry point broken = " in text and "\n" not in text
    if ":" in value:
        assert value.split()[0] in text  # the module:attr that failed


def test_a_plugin_whose_factory_raises_value_error_is_a_plugin_error(hal_plugin) -> None:
    factory = "def create(role, params, ctx):\n    raise ValueError('port must be a number')\n"
    hal_plugin("bp_fac", "bp_fac:P bp_fac:create", bp_fac=_PARAMS_OK + factory)
    ctx = registry.BuildContext(VirtualClock())
    params = registry.params_class("bp_fac")()
    registry.verify("bp_fac")  # it imports and is callable: only building fails
    with pytest.raises(registry.PluginError, match=r"HAL plugin 'bp_fac' \(bp_fac:create; "):
        registry.create("sensors", "bp_fac", params, ctx)
    with pytest.raises(registry.PluginError, match="building the sensors failed: ValueError: port"):
        registry.create("sensors", "bp_fac", params, ctx)


def test_a_plugin_factory_module_that_fails_is_found_by_verify(hal_plugin) -> None:
    hal_plugin(
        "bp_split",
        "bp_split_params:P bp_split_dev:create",
        bp_split_params=_PARAMS_OK,
        bp_split_dev="import no_such_driver_library\n",
    )
    registry.params_class("bp_split")  # the params module alone is fine
    with pytest.raises(registry.PluginError, match="cannot import bp_split_dev: ModuleNotFound"):
        registry.verify("bp_split")


def test_a_plugin_device_of_the_wrong_kind_is_a_plugin_error(hal_plugin) -> None:
    source = _PARAMS_OK + "def create(role, params, ctx):\n    return {}\n"
    hal_plugin("bp_kind", "bp_kind:P bp_kind:create", bp_kind=source)
    ctx = registry.BuildContext(VirtualClock())
    with pytest.raises(registry.PluginError, match="gave dict for sensors, not a SensorSource"):
        registry.create("sensors", "bp_kind", registry.params_class("bp_kind")(), ctx)


def test_a_broken_plugin_no_config_uses_breaks_nothing(hal_plugin) -> None:
    for kind in sorted(BROKEN):
        value, modules, _ = BROKEN[kind]
        hal_plugin(f"unused_{kind}", value, **modules)
    cfg = build(HalConfig, {"sensors": "sim", "rheostat": "sim"}, "hal")
    assert cfg.backends == ("sim",)
    assert "unused_syntax_error" in registry.names()
    assert not any(m.startswith("bp_") for m in sys.modules)


def test_a_good_plugin_serves_both_roles(hal_plugin) -> None:
    hal_plugin("still", "still_plugin:StillParams still_plugin:create", still_plugin=GOOD_PLUGIN)
    cfg = build(HalConfig, {"sensors": "still", "rheostat": "still", "still": {"angle_deg": 7}})
    assert cfg.section("still").angle_deg == 7.0
    ctx = registry.BuildContext(VirtualClock())
    sensors = registry.create("sensors", "still", cfg.section("still"), ctx)
    assert registry.create("rheostat", "still", cfg.section("still"), ctx) is sensors
    assert sensors.read().rheostat_angle_deg == 7.0


def test_a_section_of_a_broken_plugin_is_a_config_error_naming_its_key(hal_plugin) -> None:
    value, modules, _ = BROKEN["raises_at_import"]
    hal_plugin("broken", value, **modules)
    with pytest.raises(ConfigError, match=r"^hal.broken: HAL plugin 'broken' \(bp_raise:P; "):
        build(HalConfig, {"sensors": "broken", "rheostat": "sim"}, "hal")
