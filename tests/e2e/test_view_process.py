"""``regenctl run --view`` as a real process on the simulated seat: a Foxglove-protocol client
(a real WebSocket client, subprotocol ``foxglove.sdk.v1``) subscribes and receives rows equal,
character for character, to the daemon's telemetry file; the control thread runs SCHED_FIFO as
in a vehicle, and the view's threads do not.

No fixed run time and no fixed sleep: the client starts once the daemon logged the view's
address (``view_started``) and its ``ready``, knows its subscription is live from the first
status message, and the daemon ends on SIGTERM once the client is done.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from regenctl.runtime.records.messages import TOPIC_ROW, row_values
from regenctl.runtime.telemetry.schema import ROW_FORMAT
from tests.regenctl.runtime.foxglove_client import Client

ROOT = Path(__file__).resolve().parents[2]
WAIT_S = 120.0


def _config(tmp: Path) -> Path:
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data["loop"].update(lock_memory=False, realtime_priority=10)
    data["daemon"] = {"status_socket": str(tmp / "status.sock")}
    data["view"] = {"port": 0, "status_interval_s": 0.2}  # enabled by --view
    path = tmp / "c.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _events(log: Path, name: str) -> list[dict]:
    out = []
    for line in log.read_text().splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if isinstance(e, dict) and e.get("event") == name:
            out.append(e)
    return out


def _wait_event(log: Path, proc: subprocess.Popen, name: str) -> dict:
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        found = _events(log, name)
        if found:
            return found[0]
        assert proc.poll() is None, f"the daemon exited ({proc.returncode}): {log.read_text()}"
        time.sleep(0.05)  # a polling interval, not a readiness guess
    raise AssertionError(f"no {name} event in {WAIT_S:.0f} s")


def _policies(pid: int) -> dict[int, int]:
    """Scheduling policy of each thread of ``pid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = os.sched_getscheduler(int(tid))
        except OSError:  # a thread that ended meanwhile
            continue
    return out


def test_a_client_of_regenctl_run_view_gets_rows_equal_to_the_telemetry_file(tmp_path):
    csv = tmp_path / "t.csv"
    log = tmp_path / "log.jsonl"
    cmd = [sys.executable, "-m", "regenctl.cli", "run", "--config", str(_config(tmp_path))]
    with open(log, "w") as err:
        proc = subprocess.Popen(
            [*cmd, "--telemetry", str(csv), "--view", "--json"],
            cwd=ROOT,
            env={k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"},
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
        try:
            port = int(_wait_event(log, proc, "view_started")["url"].rsplit(":", 1)[1])
            _wait_event(log, proc, "ready")  # the first good cycle: the loop is SCHED_FIFO

            async def client() -> list[dict]:
                c = await Client.connect(port)
                await c.subscribe(TOPIC_ROW)
                got = [msg for _, msg in await c.messages(TOPIC_ROW, 100)]
                await c.ws.close()
                return got

            got = asyncio.run(client())
            policies = _policies(proc.pid)
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, log.read_text()[-2000:]
    summary = json.loads(out)
    assert summary["telemetry_rows_lost"] == 0
    lines = csv.read_text().splitlines()[1:]
    assert len(lines) == summary["telemetry_rows"] == summary["cycles"]
    by_cycle = {int(line.split(",", 2)[1]): line for line in lines}
    cycles = list(by_cycle)
    first = cycles.index(got[0]["cycle"])
    assert [msg["cycle"] for msg in got] == cycles[first : first + 100]  # every row, in order
    for msg in got:
        assert ROW_FORMAT % tuple(row_values(msg)) == by_cycle[msg["cycle"]]
    # the control thread (the main thread) alone is SCHED_FIFO (where it may be); the view's
    # threads are not
    (rt,) = _events(log, "realtime")
    fifo = [tid for tid, policy in policies.items() if policy == os.SCHED_FIFO]
    assert fifo == ([proc.pid] if rt["policy"] == "SCHED_FIFO" else []), (rt, policies)
    assert len(policies) > 3, policies  # the view's server threads are among them
    (stopped,) = _events(log, "view_stopped")
    assert stopped["rows_offered"] == summary["cycles"] and stopped["errors"] == 0
