"""The preview channel end to end on the bench: ``regenctl plant`` sends the simulated seat's
preview in the PREVIEW frame (config/seat.dbc) and ``regenctl run`` with the preview law reads it
over CAN, as two processes on a copy of config/bench.yaml with ``hal.can.signals.preview`` set.

* **With a sender** (``hal.sim.preview.enabled: true``, lead 0.4 s: the law's preview): after
  the first 0.5 s, at least 95 % of the rows have the preview healthy (the telemetry health
  column's preview bit clear), no cycle is fail-safe for the preview (a fail-safe cycle has a
  control channel unhealthy), and the seat is controlled.
* **Without one** (the plant's seat gives no preview, so it sends no PREVIEW frame: a vehicle
  whose preview sensor is missing): the daemon still reaches READY (an ``aux_channel`` fault
  does not hold it back, or systemd would fail the start and restart it in a loop), its
  status names the fault, every row after the start has the preview bit set, none is
  fail-safe for the preview, and the law controls as the plan law.

About 10 s each on a quiet machine (3 s of control plus both processes' start-up).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.schema import CONTROL_MASK, FAULT_AUX, PREVIEW_BIT

from .conftest import run_bench
from .test_bench import _configs

CYCLES = 300  # 3 s at 100 Hz
SETTLE_ROWS = 50  # the first 0.5 s: the preview's E2E reference and the law's floor ahead fill


def _config(tmp: Path, sender: bool) -> Path:
    """The bench config of tests/e2e/test_bench.py (a private pty, multicast group/port and
    status socket) with the preview channel on CAN, the preview law, and the seat's preview on
    or off."""
    path, _sim = _configs(tmp)
    doc = yaml.safe_load(path.read_text())
    doc["control"]["law"] = "preview"
    doc["hal"]["can"]["signals"] = {"preview": "PREVIEW.PreviewFloorVel"}
    doc["hal"]["sim"]["preview"] = {"enabled": sender, "lead_s": 0.4}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.parametrize("sender", [True, False], ids=["sender", "no-sender"])
def test_the_preview_reaches_the_law_over_can_and_a_missing_sender_still_starts(
    tmp_path, sender: bool
):
    cfg = _config(tmp_path, sender)
    run, status = run_bench(tmp_path, cfg, CYCLES, telemetry=tmp_path / "t.csv")
    assert status["law"].startswith("preview"), status
    summary = run.summary
    rows = run.rows()[SETTLE_ROWS:]
    assert len(rows) >= CYCLES - SETTLE_ROWS - 10
    stale = sum(1 for r in rows if int(r["health"]) & PREVIEW_BIT)
    # never fail-safe for the preview: a fail-safe cycle has a control channel unhealthy (on a
    # loaded machine the plant's udp_multicast sends can time out, and the daemon then fails
    # safe on the stale sensor frames for the second the plant's bus takes to recover, as it
    # must; the row's fault is then unhealthy_sample, not aux_channel)
    fail_safe = [r for r in run.rows() if int(r["branch"]) == Branch.FAIL_SAFE]
    assert len(fail_safe) == summary["fail_safe_cycles"], summary
    assert all(int(r["health"]) & CONTROL_MASK for r in fail_safe), fail_safe[:3]
    assert all(int(r["fault"]) != FAULT_AUX for r in fail_safe), fail_safe[:3]
    re_cmd = {round(float(r["re_cmd_ohm"]), 2) for r in rows}
    assert len(re_cmd) >= 10, sorted(re_cmd)  # controlled, not parked
    if sender:
        assert stale <= 0.05 * len(rows), (stale, len(rows), summary["faults"])
    else:
        assert stale == len(rows)
        assert summary["faults"].get("aux_channel", 0) >= 1, summary
        assert "aux_channel" in status["active_faults"], status
