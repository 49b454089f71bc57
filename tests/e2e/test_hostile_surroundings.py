"""The daemon survives its surroundings: a dead log pipe, a second instance, a FIFO config.

These run real ``regenctl`` processes (the failure is about file descriptors, pipes and locks
between processes). A run is waited on through the notify and status sockets and ends on
SIGTERM (see conftest.py); the figures checked are counts (cycles, rows), never durations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from regenctl.runtime.telemetry.reader import read_telemetry

from .conftest import HANG_S, sim_config

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"


def _regenctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "regenctl.cli", *args]


def test_a_dead_log_pipe_does_not_stop_or_slow_the_loop(daemon, tmp_path):
    """stderr is a pipe whose reader closed at once: every log write gets EPIPE."""
    r, w = os.pipe()
    os.close(r)  # the log reader is gone before the daemon writes its first line
    try:
        d = daemon(stderr=w, cwd=tmp_path)
    finally:
        os.close(w)
    d.wait_ready()
    d.wait_cycles(300)
    assert d.stop(signal.SIGTERM) == 0, d.stdout
    summary = d.summary
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"] >= 300
    assert summary["telemetry_rows"] == summary["cycles"] and summary["telemetry_rows_lost"] == 0
    data = read_telemetry(tmp_path / "t.csv")  # the run's file (its start event went nowhere)
    assert len(data["cycle"]) == summary["cycles"]
    assert int(data["missed"].sum()) == summary["missed_deadlines"]
    # at its rate: deadlines missed stay a small fraction (a stalled loop would miss them all).
    # Counted from the third row on: the first cycle's first read of the simulated seat loads
    # its kernels (0.2-0.4 s here under load, whatever the log does), and the row after it
    # carries the periods that skipped; that gap belongs to start-up, not to the log pipe.
    steady = data["missed"][2:]
    span = len(steady) + int(steady.sum())
    assert span >= 250, summary
    assert int(steady.sum()) < 0.1 * span, (int(data["missed"][1]), summary)


def test_a_full_log_device_does_not_stop_the_loop(daemon, tmp_path):
    with open("/dev/full", "w") as full:
        d = daemon(stderr=full, telemetry="", cwd=tmp_path)
    d.wait_ready()
    d.wait_cycles(100)
    assert d.stop(signal.SIGTERM) == 0, d.stdout
    summary = d.summary
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"] >= 100


def test_a_second_daemon_on_the_same_telemetry_file_refuses_to_start(daemon, tmp_path):
    first = daemon(cwd=tmp_path)
    first.wait_ready()  # the telemetry file is open (and locked) before the first cycle
    tel = first.telemetry
    # the second has a status socket of its own: what is tested is the telemetry file alone
    other = sim_config(tmp_path / "second" / "c.yaml")
    second = subprocess.run(
        _regenctl("run", "--config", str(other), "--duration", "1", "--telemetry", str(tel)),
        capture_output=True,
        text=True,
        timeout=HANG_S,
        cwd=tmp_path,
    )
    assert second.returncode == 2, second.stderr[-2000:]
    errors = [x for x in second.stderr.splitlines() if x.startswith("error: ")]
    assert len(errors) == 1, second.stderr[-2000:]  # (its log lines may come before or after)
    assert errors[0].startswith(f"error: {tel}: telemetry file in use")
    assert f"pid {first.pid}" in errors[0]
    first.wait_cycles(first.status()["cycles"] + 20)  # still recording after the refusal
    assert first.stop(signal.SIGTERM) == 0
    summary = first.summary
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


def test_a_dead_current_sensor_gets_a_fault_code_and_a_count(tmp_path, capsys):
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
    from regenctl.cli import main

    argv = ["simulate", "--config", str(cfg), "--duration", "5", "--telemetry", str(tel), "--json"]
    code = main(argv)  # virtual time: no process of its own needed
    out, err = capsys.readouterr()
    assert code == 0, err[-2000:]
    summary = json.loads(out)
    assert summary["faults"].get("aux_channel", 0) > 0  # counted
    data = read_telemetry(tel)
    bad = data["fault"] == FAULT_AUX
    assert bad.any()  # the rows say so
    t_bad = data["t_s"][bad]
    assert t_bad.min() >= 2.0 - 0.02 and t_bad.max() <= 3.0 + 0.02  # only while it lasted
    assert summary["fail_safe_cycles"] == 0  # control went on
