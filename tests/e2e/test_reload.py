"""SIGHUP on a running `regenctl run`: new gains show in the telemetry as u = K X from the next
cycles on; an invalid file and a changed restart-only key leave the running config in place."""

from __future__ import annotations

import signal

import pytest

from tests.e2e.test_daemon_process import daemon, rows, write_config  # noqa: F401

OLD = (4600.0, -600.0)
NEW = (2500.0, -1500.0)


def law_of(row: dict) -> tuple[float, float] | None:
    """Which K explains the row's u = k1 h + k2 zs' (None: no force asked, or neither)."""
    u = float(row["u_n"])
    if u != u:
        return None
    h, v = float(row["h_m"]), float(row["zs_dot_est_mps"])
    for k in (OLD, NEW):
        if u == pytest.approx(k[0] * h + k[1] * v, rel=1e-6, abs=1e-3):  # CSV: 9 digits
            return k
    return None


def test_sighup_swaps_gains_at_a_cycle_boundary_and_keeps_restart_keys(daemon, tmp_path):  # noqa: F811
    cfg = write_config(tmp_path / "c.yaml", control={"gains": list(OLD)})
    d = daemon(config=cfg)
    d.notify.wait_for("READY=1")
    d.wait_status(lambda s: s.get("cycles", 0) >= 50)
    seen = len(d.notify.messages)
    # new gains (live) and a new rate (restart-only): the gains go in, the rate waits
    write_config(cfg, control={"gains": list(NEW)}, loop={"rate_hz": 50.0})
    d.proc.send_signal(signal.SIGHUP)
    d.notify.wait_for("RELOADING=1", after=seen)
    d.notify.wait_for("READY=1", after=seen)
    doc = d.wait_status(lambda s: s["reload"]["applied"] == 1)
    assert doc["gains"] == list(NEW)
    assert doc["restart_pending"] == ["loop.rate_hz"]
    assert doc["reload"]["last"]["changed"] == ["control.gains"]
    # an invalid file: rejected with the config error's text, the new gains stay
    seen = len(d.notify.messages)
    cfg.write_text("control:\n  gains: [1.0, 2.0, 3.0]\n")
    d.proc.send_signal(signal.SIGHUP)
    doc = d.wait_status(lambda s: s["reload"]["rejected"] == 1)
    assert doc["reload"]["last"]["error"] == (
        f"error: {cfg}: control.gains: expected 2 numbers, got 3"
    )
    assert doc["gains"] == list(NEW)
    d.notify.wait_for("READY=1", after=seen)
    d.wait_status(lambda s: s["cycles"] >= doc["cycles"] + 20)
    assert d.finish(signal.SIGTERM) == 0
    # telemetry: the old K up to one cycle boundary, the new K from there on, nothing else
    laws = [law_of(r) for r in rows(d.telemetry)]
    forced = [k for k in laws if k is not None]
    assert len(forced) > 0.9 * len(laws)  # a force was asked in nearly every cycle
    switch = forced.index(NEW)
    assert set(forced[:switch]) == {OLD} and set(forced[switch:]) == {NEW}
    rejected = d.events("reload_rejected")
    assert rejected and "control.gains: expected 2 numbers, got 3" in rejected[0]["error"]
    assert d.events("reload_needs_restart")[0]["keys"] == ["loop.rate_hz"]
