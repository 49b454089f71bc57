"""`regenctl run` as a real process on the simulated seat: sd_notify against a datagram socket
the test listens on, SIGTERM, SIGKILL and what the telemetry keeps.

No timed assertions and no fixed run time: the tests wait for what the daemon tells (notify
datagrams, status answers, rows on disk; see conftest.py) and end the run with a signal.
"""

from __future__ import annotations

import json
import signal

import pytest

from .conftest import csv_rows, wait_until


def test_notify_ready_watchdog_status_and_sigterm_parks_flushes_and_exits_0(daemon):
    d = daemon()
    d.wait_ready()
    d.notify.wait_for("WATCHDOG=1", proc=d)
    doc = d.wait_cycles(150)  # a stats line has passed
    assert doc["mode"] == "control" and doc["ready"] is True
    assert set(doc["health"].values()) == {"OK"}
    assert doc["notify"]["watchdog_interval_s"] == pytest.approx(0.1)
    assert doc["energy_j"] > 0 and doc["timing_us"]["lateness"]["p50_us"] >= 0
    status_path = d.status_path
    assert d.stop(signal.SIGTERM) == 0
    messages = d.notify.drain()
    status = [m for m in messages if m.startswith("STATUS=")]
    assert status and "Re " in status[-1]
    assert messages.index(next(m for m in messages if "READY=1" in m)) < messages.index(
        next(m for m in messages if m == "WATCHDOG=1")
    )  # READY first: the watchdog starts with the first good cycle
    assert any("STOPPING=1" in m for m in messages)
    parked = d.events("rheostat_parked")
    assert parked and parked[-1]["reached"] is True and parked[-1]["fail_safe_ohm"] == 5.0
    summary = d.summary
    assert len(csv_rows(d.telemetry)) == summary["telemetry_rows"] > 0  # flushed: nothing lost
    assert summary["telemetry_rows_lost"] == 0
    assert not status_path.exists()  # the socket file is removed


def _analyzable(path) -> bool:
    """Whether ``regenctl analyze`` would evaluate the file as it is on disk now (a healthy
    stretch of 5 s: on a loaded machine, missed periods and overruns can delay that)."""
    from regenctl.studies.evaluation.analysis import analyze_telemetry

    try:
        analyze_telemetry(path)
    except ValueError:
        return False
    return True


def test_sigkill_keeps_every_row_already_on_disk_and_the_file_stays_readable(daemon, capsys):
    """The writer keeps the file within about a second of the loop (flush_interval_s = 1 s
    plus one batch of 10 rows); a SIGKILL then costs only what was not flushed yet."""
    d = daemon()
    d.wait_ready()
    d.wait_rows(lambda r: len(r) >= 650, ">= 650 rows")
    wait_until(
        lambda: _analyzable(d.telemetry), "a record analyze evaluates", proc=d, interval_s=0.5
    )
    seen: dict[str, int] = {}

    def within_a_second() -> bool:
        cycles = d.status()["cycles"]  # rows recorded by the loop (one per cycle run) ...
        seen["cycles"], seen["on_disk"] = cycles, len(d.rows())  # ... and those on disk
        return cycles - seen["on_disk"] <= 100 + 10 + 25

    wait_until(within_a_second, "the file within about a second of the loop", proc=d)
    d.popen.send_signal(signal.SIGKILL)
    assert d.stop(None) == -signal.SIGKILL
    got = csv_rows(d.telemetry)
    assert len(got) >= seen["on_disk"] >= seen["cycles"] - 135  # the kill took nothing back
    cycles = [int(r["cycle"]) for r in got]
    assert cycles == sorted(set(cycles))  # in order, none twice
    from regenctl.cli import main

    code = main(["analyze", str(d.telemetry), "--settle", "0", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert json.loads(out)["segments"]["evaluated_s"] >= 5.0
