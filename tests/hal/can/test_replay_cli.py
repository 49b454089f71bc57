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


# --- hostile traces: bounded, reported, never a hang or invalid JSON -------------------------
def _strict_json(text: str) -> dict:
    """The summary as JSON, refusing NaN and Infinity (not JSON)."""

    def refuse(const: str) -> float:
        raise ValueError(f"{const} in the JSON output")

    return json.loads(text, parse_constant=refuse)


def _candump(path: Path, stamps: list[str]) -> None:
    """A candump .log with one period of the four sensor frames per time stamp."""
    frames = _drive(1765830000.0, len(stamps))
    lines = []
    for i, (_t, fid, data) in enumerate(f for f in frames if f[1] != 0x100):
        lines.append(f"({stamps[i // 4]}) vcan0 {fid:03X}#{data.hex().upper()}\n")
    path.write_text("".join(lines))


def _replay(trace: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict | None, str]:
    code = main(["replay", str(trace), "--config", "config/bench.yaml", "--json"])
    cap = capsys.readouterr()
    return code, (_strict_json(cap.out) if cap.out.strip() else None), cap.err


def _stamps(n: int) -> list[str]:
    return [f"{1765830000.0 + 0.01 * k:.6f}" for k in range(n)]


@pytest.mark.parametrize("last", ["1e12", "1e300", "inf", "nan"])
def test_a_bad_time_stamp_at_the_end_ends_the_replay_there_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], last: str
) -> None:
    monkeypatch.chdir(ROOT)
    trace = tmp_path / "end.log"
    _candump(trace, [*_stamps(20), last])
    code, out, err = _replay(trace, capsys)
    assert code == 1
    assert out is not None and out["cycles"] <= 22 and 0.0 <= out["trace_s"] < 0.2
    assert out["trace_frames"] == 80  # the good frames, then the bad one ends the trace
    assert err.splitlines()[-1].startswith(f"error: {trace}: ")
    assert "frame 81" in err


@pytest.mark.parametrize("first", ["-5.0", "nan", "inf"])
def test_a_bad_first_time_stamp_is_a_usage_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], first: str
) -> None:
    monkeypatch.chdir(ROOT)
    trace = tmp_path / "start.log"
    _candump(trace, [first, *_stamps(20)[1:]])
    code, out, err = _replay(trace, capsys)
    assert code == 2 and out is None
    assert err.strip().splitlines()[-1].startswith("error: ") and "frame 1" in err


def test_a_time_reversed_trace_is_reported_not_replayed_as_one_cycle(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    trace = tmp_path / "reversed.log"
    _candump(trace, _stamps(100)[::-1])
    code, out, err = _replay(trace, capsys)
    assert code == 1 and out is not None and out["trace_s"] == 0.0
    assert "time runs backwards" in err


def test_a_huge_first_time_stamp_gives_valid_json_and_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    trace = tmp_path / "huge.log"
    _candump(trace, ["1.7e308", *_stamps(20)[1:]])
    code, out, err = _replay(trace, capsys)
    assert code == 1 and out is not None and out["trace_s"] == 0.0
    assert "time runs backwards" in err


def test_frames_slightly_out_of_order_are_taken_within_the_tolerance(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    trace = tmp_path / "jitter.log"
    stamps = _stamps(50)
    stamps[20] = f"{float(stamps[19]) - 0.0005:.6f}"  # 0.5 ms before the one before it
    _candump(trace, stamps)
    code, out, _err = _replay(trace, capsys)
    assert code == 0 and out is not None and out["trace_frames"] == 200


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_a_truncated_binary_trace_is_replayed_as_far_as_it_goes_and_reported(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    suffix: str,
) -> None:
    monkeypatch.chdir(ROOT)
    whole = tmp_path / f"whole{suffix}"
    _write_trace(whole, _drive(1765830000.0, 300))
    cut = tmp_path / f"cut{suffix}"
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    code, out, _err = _replay(whole, capsys)
    assert code == 0 and out is not None and out["trace_frames"] == 1500
    code, out, err = _replay(cut, capsys)
    assert code == 1 and out is not None and 0 < out["trace_frames"] < 1500
    assert "cut short" in err
