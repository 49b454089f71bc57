"""The systemd unit is valid and starts the daemon with a config that exists in the tree."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "regenctl.service"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")
def test_unit_passes_systemd_analyze_verify():
    out = subprocess.run(
        ["systemd-analyze", "verify", str(UNIT)], capture_output=True, text=True, timeout=60
    )
    # verify also complains about the host (no systemd as PID 1); only lines about our unit count
    ours = [line for line in (out.stdout + out.stderr).splitlines() if "regenctl.service" in line]
    assert ours == []


def test_unit_runs_the_daemon_and_keeps_rt_for_the_control_thread_only():
    keys = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            k, v = line.split("=", 1)
            keys.setdefault(k.strip(), []).append(v.strip())
    assert keys["ExecStart"][0].startswith(
        "/usr/bin/env regenctl run --config /etc/regenctl/regenctl.yaml"
    )
    assert keys["LimitRTPRIO"] == ["90"]
    assert "CPUSchedulingPolicy" not in keys  # would make the telemetry thread FIFO too
    assert keys.get("RestrictRealtime", ["no"]) != ["yes"]  # would forbid SCHED_FIFO
