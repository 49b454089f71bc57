"""`regenctl reload --pid` (the units' ExecReload=) on a real daemon: exit 0 when the new file
was applied, 1 with the config error when it was rejected; the status names the reload."""

from __future__ import annotations

import signal
import subprocess

import yaml

from .conftest import HANG_S, ROOT, regenctl, sim_config

OLD = [4600.0, -600.0]
NEW = [2500.0, -1500.0]


def reload(pid: int, cfg) -> subprocess.CompletedProcess:
    return subprocess.run(
        regenctl("reload", "--pid", str(pid), "--socket", str(cfg.parent / "status.sock")),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )


def test_reload_exits_0_when_applied_and_1_when_rejected(daemon, tmp_path):
    cfg = sim_config(tmp_path / "c.yaml", control={"gains": OLD})
    d = daemon(config=cfg, watchdog_usec=2_000_000)
    d.wait_ready()
    data = yaml.safe_load(cfg.read_text())
    data["control"]["gains"] = NEW
    cfg.write_text(yaml.safe_dump(data))
    ok = reload(d.pid, cfg)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.strip() == "reload 1 applied: changed control.gains"
    doc = d.status()
    assert doc["reload"]["last"]["id"] == 1 and doc["reload"]["last"]["result"] == "applied"
    d.wait_status(lambda s: s["gains"] == NEW, "the new gains")
    cfg.write_text("control:\n  gains: [1.0, 2.0, 3.0]\n")
    bad = reload(d.pid, cfg)
    assert bad.returncode == 1
    assert bad.stderr.strip() == (
        f"error: reload 2 rejected: error: {cfg}: control.gains: expected 2 numbers, got 3"
    )
    doc = d.status()
    assert doc["reload"]["last"]["result"] == "rejected" and doc["gains"] == NEW
    wrong = reload(d.pid + 100000, cfg)  # not the daemon behind the socket
    assert wrong.returncode == 1 and "not of" in wrong.stderr
    assert d.stop(signal.SIGTERM) == 0
