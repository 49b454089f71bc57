"""The daemon end to end on the simulated seat: Fig. 15, real-time run, faults, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from hal.sim.excitation import parse_scenario
from regenctl.cli import main
from regenctl.runtime import app
from regenctl.runtime.config import load_config, parse_config
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.reader import read_telemetry
from regenctl.runtime.telemetry.schema import COLUMNS

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"


@pytest.fixture(scope="module", params=["sim.yaml", "wide-stroke.yaml"])
def fig15(request):
    """The paper's Fig. 15 sweep (1 -> 3 Hz in 40 s, 30 mm) on the integrated plant, with the
    real +-60 mm stroke (50 Ohm hits the stops) and with the paper's unlimited one."""
    cfg = load_config(ROOT / "config" / request.param)
    exc = parse_scenario("sweep", cfg.hal.sim.excitation)
    out = {}
    for spec in ("fixed:50", "fixed:0", "hinf"):
        sim = app.simulate(cfg, excitation=exc, controller_spec=spec)
        tr = sim.truth
        out[spec] = {
            "peak_zs": float(np.max(np.abs(tr["zs"]))),
            "rms_acc": float(np.sqrt(np.mean(tr["zs_acc"] ** 2))),
            "cycles": sim.loop.cycles,
        }
    return out


def test_fig15_sweep_soft_seat_shows_the_resonance_peak(fig15):
    assert fig15["fixed:50"]["cycles"] == 4000
    assert fig15["fixed:50"]["peak_zs"] > 2.0 * fig15["fixed:0"]["peak_zs"]
    assert fig15["fixed:50"]["peak_zs"] > fig15["hinf"]["peak_zs"]


def test_fig15_sweep_hinf_keeps_the_peak_down_with_the_lowest_acceleration(fig15):
    # The H-infinity peak stays much closer to the hard seat's than to the soft seat's...
    assert fig15["hinf"]["peak_zs"] < 0.6 * fig15["fixed:50"]["peak_zs"]
    assert fig15["hinf"]["peak_zs"] < 1.7 * fig15["fixed:0"]["peak_zs"]
    # ...while its seat acceleration is the lowest of the three.
    assert fig15["hinf"]["rms_acc"] < fig15["fixed:0"]["rms_acc"]
    assert fig15["hinf"]["rms_acc"] < fig15["fixed:50"]["rms_acc"]


def test_run_10_s_real_time_counts_every_period_and_every_row(tmp_path, capsys):
    tele = tmp_path / "run.csv"
    rc = main(
        ["run", "--config", str(SIM_YAML), "--duration", "10", "--json", "--telemetry", str(tele)]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert abs(summary["cycles"] + summary["missed_deadlines"] - 1000) <= 1
    assert summary["telemetry_rows"] == summary["cycles"]
    data = read_telemetry(tele)
    assert len(data["t_s"]) == summary["cycles"]
    assert set(summary["timing"]) == {"lateness", "read", "compute", "write", "record"}
    # misses are reported in the rows, never hidden: skipped + run = grid periods
    assert int(data["missed"].sum()) == summary["missed_deadlines"]


def test_simulate_json_has_the_promised_fields(capsys):
    rc = main(
        [
            "simulate",
            "--config",
            str(SIM_YAML),
            "--scenario",
            "sine",
            "--controller",
            "hinf",
            "--duration",
            "5",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "cycles",
        "missed_deadlines",
        "rms_seat_acc",
        "max_deflection_m",
        "max_seat_displacement_m",
        "power_rms_w",
        "power_max_w",
        "energy_j",
        "real_time_factor",
    ):
        assert key in out, key
    assert out["cycles"] == 500 and out["missed_deadlines"] == 0
    assert out["energy_j"] > 0


def _fault_cfg(mode: str, channel: str = "seat_acc"):
    cfg = load_config(SIM_YAML)
    data = {
        "hal": {"sim": {"faults": {channel: {"mode": mode, "start_s": 2.0, "duration_s": 1.0}}}}
    }
    faulty = parse_config(data)
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", faulty.hal.sim))


@pytest.mark.parametrize("mode", ["nan", "freeze", "out_of_range", "dropout"])
def test_sensor_fault_goes_fail_safe_keeps_rate_and_rows_then_recovers(tmp_path, mode):
    cfg = _fault_cfg(mode)
    tele = tmp_path / "f.csv"
    sim = app.simulate(cfg, duration_s=6.0, controller_spec="hinf", telemetry_path=str(tele))
    assert sim.loop.cycles == 600 and sim.loop.missed_deadlines == 0
    d = read_telemetry(tele)
    assert len(d["t_s"]) == 600  # nothing lost
    t = d["t_s"] - d["t_s"][0]
    during = (t > 2.05) & (t < 2.95)
    after = t > 3.6
    assert np.all(d["branch"][during] == Branch.FAIL_SAFE)
    assert np.all(d["fault"][during] == 2)
    assert not np.any(d["branch"][after] == Branch.FAIL_SAFE)
    # the fail-safe resistance (5 Ohm = 10 deg) is reached within the rate limit
    assert np.allclose(d["angle_cmd_deg"][(t > 2.5) & (t < 2.95)], 10.0)
    assert sim.loop.faults["unhealthy_sample"] >= 90


def test_telemetry_has_units_in_every_column_header(tmp_path):
    tele = tmp_path / "u.csv"
    app.simulate(load_config(SIM_YAML), duration_s=0.5, telemetry_path=str(tele))
    header = tele.read_text().splitlines()[0].split(",")
    assert tuple(header) == COLUMNS


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--duration", "-1"], "expected seconds"),
        (["run", "--duration", "ten"], "expected seconds"),
        (["simulate", "--controller", "pid"], "--controller:"),
        (["simulate", "--controller", "fixed:90"], "--controller:"),
        (["simulate", "--scenario", "earthquake"], "--scenario:"),
        (["simulate", "--scenario", "sine:freq=2"], "--scenario:"),
        (["simulate", "--plant", "quarter"], "invalid choice"),
        (["run", "--controller", "fixed:60", "--duration", "1"], "outside the rheostat's range"),
        (["run", "--duration", "1", "--telemetry", "/proc/no/x.csv"], "error: /proc/no"),
        (["simulate", "--seed", "-1"], "expected a whole number >= 0"),
        (["simulate", "--duration", "1e-9"], "shorter than one control period"),
        (["simulate", "--scenario", "replay:/nonexistent/floor.csv"], "no such file"),
    ],
)
def test_bad_command_line_gives_a_clear_error_and_exit_2(argv, message, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_missing_config_file_exits_78(capsys):
    assert main(["run", "--config", "/nonexistent.yaml"]) == 78  # EX_CONFIG: no restart
    assert "no such file" in capsys.readouterr().err
