"""The systemd units are valid, notify systemd, allow real time for the control thread only, and
are hardened down to the exposure the README states."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNITS = {
    "regenctl.service": 2.0,  # the vehicle: CAN + serial, no numba
    "regenctl-bench.service": 2.0,  # the simulated seat in-process
}
needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze missing"
)


def keys_of(name: str) -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in (ROOT / "systemd" / name).read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            k, v = line.split("=", 1)
            keys.setdefault(k.strip(), []).append(v.strip())
    return keys


@needs_analyze
@pytest.mark.parametrize("name", sorted(UNITS))
def test_unit_passes_systemd_analyze_verify(name):
    out = subprocess.run(
        ["systemd-analyze", "verify", str(ROOT / "systemd" / name)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    # verify also complains about the host (no systemd as PID 1); only lines about our unit count
    ours = [line for line in (out.stdout + out.stderr).splitlines() if name in line]
    assert ours == []


@needs_analyze
@pytest.mark.parametrize("name", sorted(UNITS))
def test_unit_exposure_is_at_most_the_stated_level(name):
    out = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(ROOT / "systemd" / name)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout + out.stderr)
    assert found is not None, out.stdout + out.stderr
    assert float(found.group(1)) <= UNITS[name]


@pytest.mark.parametrize("name", sorted(UNITS))
def test_unit_notifies_reloads_and_keeps_rt_for_the_control_thread_only(name):
    keys = keys_of(name)
    assert keys["Type"] == ["notify"]
    assert keys["WatchdogSec"] and keys["Restart"] == ["on-failure"]
    assert keys["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert keys["User"] == ["regenctl"] and keys["StateDirectory"] == ["regenctl"]
    assert keys["RuntimeDirectory"] == ["regenctl"]  # the status socket's directory
    assert keys["ExecStart"][0].startswith("/usr/bin/env regenctl run --config /etc/regenctl/")
    assert keys["LimitRTPRIO"] == ["90"] and keys["LimitMEMLOCK"] == ["infinity"]
    assert "CPUSchedulingPolicy" not in keys  # would make the telemetry thread FIFO too
    assert keys.get("RestrictRealtime", ["no"]) != ["yes"]  # would forbid SCHED_FIFO
    allowed = " ".join(keys["SystemCallFilter"])
    for call in ("sched_setscheduler", "sched_setaffinity", "mlockall"):
        assert call in allowed


def test_vehicle_unit_refuses_wx_memory_and_ip_and_allows_only_its_devices():
    keys = keys_of("regenctl.service")
    assert keys["MemoryDenyWriteExecute"] == ["yes"]  # no numba on CAN + serial
    assert keys["RestrictAddressFamilies"] == ["AF_UNIX AF_CAN AF_NETLINK"]
    assert keys["DevicePolicy"] == ["closed"]
    assert all(d.startswith("/dev/tty") or "regenctl" in d for d in keys["DeviceAllow"])


def test_daemon_on_can_and_serial_does_not_import_numba():
    """MemoryDenyWriteExecute=yes holds only while nothing JIT-compiles in the daemon."""
    code = (
        "import sys, regenctl.cli, regenctl.runtime.app, regenctl.runtime.service.daemon, "
        "regenctl.runtime.config as c; "
        "c.load_config(None); print('numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert out.stdout.strip() == "False", out.stderr
