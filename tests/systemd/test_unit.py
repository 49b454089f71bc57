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
    # verify also complains about the host (no systemd as PID 1); only lines about our unit count,
    # and not that regenctl is not installed on this host (tests/systemd/nspawn.sh runs the units
    # where it is)
    missing = "Command /usr/local/bin/regenctl is not executable"
    ours = [
        line
        for line in (out.stdout + out.stderr).splitlines()
        if name in line and not (missing in line and not Path("/usr/local/bin/regenctl").exists())
    ]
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
    # systemctl reload fails when the file was rejected: regenctl reload waits for the outcome
    assert keys["ExecReload"] == ["/usr/local/bin/regenctl reload --pid $MAINPID"]
    assert keys["SyslogIdentifier"] == ["regenctl"]
    assert "78" in keys["RestartPreventExitStatus"][0].split()  # a bad config: no restart loop
    assert keys["User"] == ["regenctl"] and keys["StateDirectory"] == ["regenctl"]
    assert keys["RuntimeDirectory"] == ["regenctl"]  # the status socket's directory
    # regenctl itself is the main process (no /usr/bin/env in front); the summary is one JSON line
    assert keys["ExecStart"][0].startswith("/usr/local/bin/regenctl run --json --config /etc/")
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


@pytest.mark.parametrize("name", sorted(UNITS))
def test_the_config_a_unit_names_is_shipped_and_valid(name):
    """config/<name>.yaml is what the unit reads as /etc/regenctl/<name>.yaml."""
    exec_start = keys_of(name)["ExecStart"][0].split()
    config = exec_start[exec_start.index("--config") + 1]
    shipped = ROOT / "config" / Path(config).name
    assert config == f"/etc/regenctl/{shipped.name}" and shipped.exists()
    out = subprocess.run(
        [sys.executable, "-m", "regenctl.cli", "check-config", str(shipped)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    if name == "regenctl.service":  # the vehicle's DBC is /etc/regenctl/seat.dbc once installed
        assert out.returncode == 0 or "seat.dbc" in out.stderr, out.stderr
    else:
        assert out.returncode == 0, out.stderr


def test_the_vehicle_unit_waits_for_can0_without_being_stopped_by_it():
    keys = keys_of("regenctl.service")
    assert "sys-subsystem-net-devices-can0.device" in keys["Wants"][0]
    assert "sys-subsystem-net-devices-can0.device" in keys["After"][0]
    assert "BindsTo" not in keys  # a CAN driver reset must not stop the daemon
