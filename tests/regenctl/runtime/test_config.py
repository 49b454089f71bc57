"""Config files: the shipped ones validate, bad ones stop start-up with a clear message."""

from __future__ import annotations

from pathlib import Path

import pytest

from regenctl.cli import main
from regenctl.runtime.config import Config, ConfigError, load_config

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("path", sorted((ROOT / "config").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_validate(path):
    cfg = load_config(path)
    assert isinstance(cfg, Config)


def test_default_config_is_the_paper_setup():
    cfg = load_config(ROOT / "config" / "sim.yaml")
    assert cfg.loop.rate_hz == 100.0
    assert cfg.period_s == pytest.approx(0.01)
    assert cfg.control.law == "hinf"
    assert cfg.control.gains == (4600.0, -600.0)
    assert (cfg.hal.sensors, cfg.hal.rheostat) == ("sim", "sim")
    assert cfg.hal.sim.excitation.kind == "random"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("control:\n  gains: [1, 2, 3]\n", "control.gains: expected 2 numbers, got 3"),
        ("loop:\n  rate_hz: 0\n", "loop.rate_hz: 0.0 is below the minimum 1.0 Hz"),
        ("loop:\n  rate: 100\n", "loop.rate: unknown option"),
        ("hal:\n  sensors: can0\n", "hal.sensors: expected one of sim, can, serial; got 'can0'"),
        ("hal:\n  sensors: serial\n", "hal.sensors: backend 'serial' cannot provide the sensors"),
        ("hal:\n  backend: sim\n", "hal.backend: unknown option: hal.backend is now two keys"),
        ("hal:\n  excitation: {}\n", "hal.excitation: unknown option: the floor excitation"),
        ("hal:\n  vcan: {}\n", "hal.vcan: unknown option (valid here: sensors, rheostat, sim"),
        ("control:\n  fail_safe_ohm: 80\n", "control.fail_safe_ohm: 80.0 is above the maximum"),
        ("control: [1, 2]\n", "control: expected a mapping"),
        ("- just\n- a list\n", "(top level): expected a mapping"),
        ("loop: {rate_hz: 100\n", "invalid YAML: line"),
        ("loop:\n  rate_hz: 100\n  rate_hz: 50\n", "key 'rate_hz' appears twice"),
        ("control:\n  model: {r_min: 10}\n", "fail_safe_ohm: 5 Ohm is outside the model's"),
        ("hal:\n  sim:\n    excitation: {kind: replay}\n", "hal.sim: excitation.kind is replay"),
    ],
)
def test_bad_config_names_file_key_and_problem(tmp_path, text, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert str(ei.value).startswith(f"{path}: ")
    assert expected in str(ei.value)


def test_exponent_numbers_and_empty_sections_read_as_an_engineer_means_them(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("loop:\n  # rate_hz: 200\nhal:\n  sim:\n    dt_s: 5e-4\n")
    cfg = load_config(path)
    assert cfg.hal.sim.dt_s == 5e-4
    assert cfg.loop == Config().loop


def test_file_that_is_not_text_is_a_config_error(tmp_path):
    path = tmp_path / "b.yaml"
    path.write_bytes(b"loop:\n  rate_hz: \xff\xfe\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(path)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.yaml")


def test_empty_file_gives_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_config(path) == Config()


def test_check_config_prints_effective_config(capsys):
    assert main(["check-config", str(ROOT / "config" / "sim.yaml")]) == 0
    out = capsys.readouterr().out
    assert "valid" in out
    assert "gains: [4600.0, -600.0]  # [N/m, N s/m] (live)" in out
    assert "ks_npm: 4600.0" in out


def test_check_config_bad_file_exits_78_with_error_line(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("control:\n  gains: [1, 2, 3]\n")
    assert main(["check-config", str(path)]) == 78  # EX_CONFIG
    err = capsys.readouterr().err
    assert err.strip() == f"error: {path}: control.gains: expected 2 numbers, got 3"


def test_default_config_runs_the_documented_standard_random_scenario():
    from hal.sim.excitation import parse_scenario
    from regenctl.studies.evaluation import compare

    cfg = load_config(ROOT / "config" / "sim.yaml")
    assert cfg.hal.sim.seed == compare.STANDARD_SEED
    assert cfg.hal.sim.excitation == parse_scenario(
        compare.STANDARD_RANDOM_SCENARIO, cfg.hal.sim.excitation
    )


def test_controller_and_simulated_seat_disagreeing_is_warned(tmp_path, capsys):
    path = tmp_path / "w.yaml"
    path.write_text("hal:\n  sim:\n    rheostat: {rate_limit_deg_s: 300}\n")
    cfg = load_config(path)
    assert cfg.warnings() == [
        "control.rheostat.rate_limit_deg_s = 1500 but hal.sim.rheostat.rate_limit_deg_s = 300 "
        "(controller and simulated seat disagree)"
    ]
    assert main(["check-config", str(path)]) == 0
    assert "# warning: control.rheostat.rate_limit_deg_s = 1500" in capsys.readouterr().out
    assert load_config(ROOT / "config" / "sim.yaml").warnings() == []
