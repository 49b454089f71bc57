"""``regenctl replay TRACE``: a recorded CAN trace through the configured controller."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from regenctl.cli import main

from .test_record_replay import _drive, _write_trace

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def trace(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(ROOT)  # the configs name config/seat.dbc relative to the checkout
    path = tmp_path / "vehicle.blf"
    _write_trace(path, _drive(1765830000.0, 200, gap=range(100, 110)))
    return path


def test_replay_runs_the_trace_to_its_end_and_writes_telemetry(
    trace: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    telemetry = tmp_path / "replay.csv"
    code = main(
        [
            "replay",
            str(trace),
            "--config",
            "config/bench.yaml",
            "--controller",
            "fixed:20",
            "--telemetry",
            str(telemetry),
            "--json",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert 199 <= out["cycles"] <= 202  # 2 s of trace at 100 Hz
    assert out["trace_frames"] == 5 * 190
    assert out["recorded_commands"] == 190
    assert out["replayed_commands"] == out["cycles"] + 1  # and the park at the end
    assert out["LASER_DEFLECTION.lost"] == 10 and out["LASER_DEFLECTION.timeouts"] == 1
    assert out["law"] == "fixed:20.0"
    assert out["faults"].get("unhealthy_sample", 0) >= 1  # the 100 ms recording gap
    assert "rheostat_tracking" not in out["faults"]  # the trace's rheostat is not ours
    # the vehicle commanded 40 + (k % 10) deg; fixed:20 commands 40 deg (2 deg per Ohm)
    assert out["command_max_diff_deg"] == pytest.approx(9.0, abs=0.01)
    with telemetry.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == out["cycles"]


def test_replay_of_a_missing_trace_is_a_usage_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    code = main(["replay", str(tmp_path / "nope.blf"), "--config", "config/bench.yaml"])
    assert code == 2
    assert "nope.blf" in capsys.readouterr().err
