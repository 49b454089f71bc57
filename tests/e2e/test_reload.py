"""SIGHUP on a running `regenctl run`: new gains show in the telemetry as u = K X from the next
cycles on; an invalid file and a changed restart-only key leave the running config in place."""

from __future__ import annotations

import signal

import pytest

from .conftest import csv_rows, sim_config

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


def test_sighup_swaps_gains_at_a_cycle_boundary_and_keeps_restart_keys(daemon, tmp_path):
    cfg = sim_config(tmp_path / "c.yaml", control={"gains": list(OLD)})
    d = daemon(config=cfg)
    d.wait_ready()
    d.wait_cycles(50)
    seen = len(d.notify.messages)
    # new gains (live) and a new rate (restart-only): the gains go in, the rate waits
    sim_config(cfg, control={"gains": list(NEW)}, loop={"rate_hz": 50.0})
    d.popen.send_signal(signal.SIGHUP)
    d.notify.wait_for("RELOADING=1", proc=d, after=seen)
    d.notify.wait_for("READY=1", proc=d, after=seen)
    doc = d.wait_status(lambda s: s["reload"]["applied"] == 1, "reload applied")
    assert doc["gains"] == list(NEW)  # shown as applied: applied
    assert doc["restart_pending"] == ["loop.rate_hz"]
    assert doc["reload"]["last"]["changed"] == ["control.gains"]
    applied_at = doc["cycles"]
    # the rows show the new law (written within about a second: waited for, not assumed)
    d.wait_rows(lambda rows: NEW in map(law_of, rows[applied_at:]), "u = K X of the new gains")
    # an invalid file: rejected with the config error's text, the new gains stay
    seen = len(d.notify.messages)
    cfg.write_text("control:\n  gains: [1.0, 2.0, 3.0]\n")
    d.popen.send_signal(signal.SIGHUP)
    doc = d.wait_status(lambda s: s["reload"]["rejected"] == 1, "reload rejected")
    assert doc["reload"]["last"]["error"] == (
        f"error: {cfg}: control.gains: expected 2 numbers, got 3"
    )
    assert doc["gains"] == list(NEW)
    d.notify.wait_for("READY=1", proc=d, after=seen)
    d.wait_cycles(doc["cycles"] + 20)
    assert d.stop(signal.SIGTERM) == 0
    # telemetry: the old K up to one cycle boundary, the new K from there on, nothing else
    laws = [law_of(r) for r in csv_rows(d.telemetry)]
    forced = [k for k in laws if k is not None]
    assert len(forced) > 0.9 * len(laws)  # a force was asked in nearly every cycle
    switch = forced.index(NEW)
    assert set(forced[:switch]) == {OLD} and set(forced[switch:]) == {NEW}
    rejected = d.events("reload_rejected")
    assert rejected and "control.gains: expected 2 numbers, got 3" in rejected[0]["error"]
    assert d.events("reload_needs_restart")[0]["keys"] == ["loop.rate_hz"]
