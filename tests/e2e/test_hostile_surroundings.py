"""The daemon survives its surroundings: a dead log pipe, a second instance, a FIFO config.

These run real ``regenctl`` processes (the failure is about file descriptors, pipes and locks
between processes), each with a generous timeout; the timing figures they check are counts
(cycles, rows), never durations.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from regenctl.runtime.telemetry.reader import read_telemetry

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"


def _config(tmp_path: Path, **extra: str) -> Path:
    """config/sim.yaml with the memory lock off (a test process need not pin its pages)."""
    text = SIM_YAML.read_text()
    body = "".join(f"{k}\n" for k in extra.values())
    path = tmp_path / "c.yaml"
    path.write_text(text.replace("loop:\n", "loop:\n  lock_memory: false\n", 1) + body)
    return path


def _regenctl(*args: str, **kw) -> list[str]:
    return [sys.executable, "-m", "regenctl.cli", *args]


def test_a_dead_log_pipe_does_not_stop_or_slow_the_loop(tmp_path):
    """stderr is a pipe whose reader closed at once: every log write gets EPIPE."""
    cfg = _config(tmp_path)
    tel = tmp_path / "t.csv"
    r, w = os.pipe()
    os.close(r)  # the log reader is gone before the daemon writes its first line
    proc = subprocess.run(
        _regenctl(
            "run", "--config", str(cfg), "--duration", "3", "--telemetry", str(tel), "--json"
        ),
        stdout=subprocess.PIPE,
        stderr=w,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    os.close(w)
    assert proc.returncode == 0, proc.stdout
    summary = json.loads(proc.stdout)
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"] == 300
    assert summary["telemetry_rows"] == summary["cycles"] and summary["telemetry_rows_lost"] == 0
    data = read_telemetry(tel)
    assert len(data["cycle"]) == summary["cycles"]
    # at its rate: deadlines missed stay a small fraction (a stalled loop would miss them all)
    assert summary["missed_deadlines"] < 30


def test_a_full_log_device_does_not_stop_the_loop(tmp_path):
    cfg = _config(tmp_path)
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            _regenctl("run", "--config", str(cfg), "--duration", "1", "--telemetry", "", "--json"),
            stdout=subprocess.PIPE,
            stderr=full,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
    assert proc.returncode == 0
    summary = json.loads(proc.stdout)
    assert summary["cycles"] + summary["missed_deadlines"] == 100


def test_a_second_daemon_on_the_same_telemetry_file_refuses_to_start(tmp_path):
    cfg = _config(tmp_path)
    tel = tmp_path / "t.csv"
    first = subprocess.Popen(
        _regenctl(
            "run", "--config", str(cfg), "--duration", "6", "--telemetry", str(tel), "--json"
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=tmp_path,
    )
    try:
        lock = tel.with_name(tel.name + ".lock")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the first holds the lock
            if lock.exists() and lock.read_text().strip() == str(first.pid):
                break
            time.sleep(0.05)
        else:
            pytest.fail("the first daemon never took the telemetry lock")
        second = subprocess.run(
            _regenctl("run", "--config", str(cfg), "--duration", "1", "--telemetry", str(tel)),
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
        assert second.returncode == 2
        err = second.stderr.strip().splitlines()
        assert err[-1].startswith(f"error: {tel}: telemetry file in use")
        assert f"pid {first.pid}" in err[-1]
        out, _ = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0
    summary = json.loads(out)
    # the second truncated nothing: every row of the first is in the file, in order
    data = read_telemetry(tel)
    assert len(data["cycle"]) == summary["cycles"] == summary["telemetry_rows"]
    assert summary["telemetry_rows_lost"] == 0


def test_a_fifo_as_config_file_is_refused_at_once(tmp_path):
    fifo = tmp_path / "c.yaml"
    os.mkfifo(fifo)
    for cmd in (["check-config", str(fifo)], ["run", "--config", str(fifo), "--duration", "1"]):
        proc = subprocess.run(
            _regenctl(*cmd), capture_output=True, text=True, timeout=60, cwd=tmp_path
        )
        assert proc.returncode == 78  # EX_CONFIG
        assert (
            proc.stderr.strip() == f"error: {fifo}: not a regular file (a FIFO, socket or device)"
        )


def test_analyze_of_a_fifo_or_device_does_not_hang(tmp_path):
    fifo = tmp_path / "t.csv"
    os.mkfifo(fifo)
    for target in (str(fifo), "/dev/zero"):
        proc = subprocess.run(
            _regenctl("analyze", target), capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ")


def test_a_dead_current_sensor_gets_a_fault_code_and_a_count(tmp_path):
    """A channel the law does not need going bad is not invisible (loop fault aux_channel)."""
    import yaml

    from regenctl.runtime.telemetry.schema import FAULT_AUX

    doc = yaml.safe_load(SIM_YAML.read_text())
    doc.setdefault("loop", {})["lock_memory"] = False
    faults = doc["hal"]["sim"].setdefault("faults", {})
    faults["current"] = {"mode": "nan", "start_s": 2.0, "duration_s": 1.0}
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    tel = tmp_path / "t.csv"
    proc = subprocess.run(
        _regenctl(
            "simulate", "--config", str(cfg), "--duration", "5", "--telemetry", str(tel), "--json"
        ),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["faults"].get("aux_channel", 0) > 0  # counted
    data = read_telemetry(tel)
    bad = data["fault"] == FAULT_AUX
    assert bad.any()  # the rows say so
    t_bad = data["t_s"][bad]
    assert t_bad.min() >= 2.0 - 0.02 and t_bad.max() <= 3.0 + 0.02  # only while it lasted
    assert summary["fail_safe_cycles"] == 0  # control went on
