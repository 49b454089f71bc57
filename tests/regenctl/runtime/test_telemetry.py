"""The background CSV writer: every row lands, in order, with header and rotation."""

import csv

import pytest

from regenctl.runtime.telemetry.reader import read_telemetry
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter


def _row(i):
    return tuple(
        float(i) if c not in ("cycle", "branch", "health", "fault", "missed") else i
        for c in COLUMNS
    )


def test_rows_written_equal_rows_recorded(tmp_path):
    path = tmp_path / "t.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=7), path)
    with w:
        for i in range(1003):
            w.record(_row(i))
    assert w.rows_written == w.rows_recorded == 1003
    with open(path) as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(COLUMNS)
    assert len(rows) == 1004
    assert [int(r[1]) for r in rows[1:]] == list(range(1003))


def test_read_back_as_arrays(tmp_path):
    path = tmp_path / "t.csv"
    with TelemetryWriter(TelemetryConfig(), path) as w:
        for i in range(25):
            w.record(_row(i))
    data = read_telemetry(path)
    assert set(data) == set(COLUMNS)
    assert data["h_m"][24] == pytest.approx(24.0)


def test_rotation_keeps_every_row_and_header(tmp_path):
    path = tmp_path / "t.csv"
    cfg = TelemetryConfig(rotate_mb=0.02, keep=100, batch_rows=10)
    with TelemetryWriter(cfg, path) as w:
        for i in range(2000):
            w.record(_row(i))
    files = sorted(tmp_path.glob("t*.csv"))
    assert len(files) > 2
    cycles = []
    for f in files:
        with open(f) as fh:
            rows = list(csv.reader(fh))
        assert rows[0] == list(COLUMNS)
        cycles += [int(r[1]) for r in rows[1:]]
    assert sorted(cycles) == list(range(2000))


def test_rotation_drops_only_beyond_keep(tmp_path):
    path = tmp_path / "t.csv"
    cfg = TelemetryConfig(rotate_mb=0.02, keep=1, batch_rows=10)
    with TelemetryWriter(cfg, path) as w:
        for i in range(2000):
            w.record(_row(i))
    assert sorted(p.name for p in tmp_path.glob("t*.csv")) == ["t.1.csv", "t.csv"]


def test_a_row_that_cannot_be_formatted_is_counted_and_the_rest_written(tmp_path):
    path = tmp_path / "t.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=4), path)
    w.open()
    w.record(("not", "numbers"))
    for i in range(50):
        w.record(_row(i))
    w.close()
    assert w.rows_rejected == 1
    assert w.rows_written == 50 and w.error is None
    assert len(path.read_text().splitlines()) == 51


def test_disk_full_is_reported_and_rows_written_counts_only_what_is_on_disk():
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=0.0), "/dev/full")
    w.open()
    for i in range(300):
        w.record(_row(i))  # never blocks, even though nothing can be written
    w.close()
    assert isinstance(w.error, OSError)
    assert w.rows_recorded == 300
    assert w.rows_written == 0
    assert w.rows_dropped == 300 and w.errors >= 1


def test_rows_reach_the_file_within_the_flush_interval_while_running(tmp_path):
    import time

    path = tmp_path / "t.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=5, flush_interval_s=0.2), path)
    w.open()
    try:
        for i in range(5):
            w.record(_row(i))
        deadline = time.monotonic() + 10.0  # generous: the VM can stall; 0.2 s is the design
        lines = 0
        while time.monotonic() < deadline:
            lines = len(path.read_text().splitlines())
            if lines == 6:
                break
            time.sleep(0.05)
        assert lines == 6  # header + 5 rows on disk before close()
    finally:
        w.close()


def test_reading_a_file_that_is_not_telemetry_names_the_file(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"x\.csv: not a regenctl telemetry file"):
        read_telemetry(bad)


def test_reading_a_header_only_file_is_a_clear_error(tmp_path):
    empty = tmp_path / "e.csv"
    empty.write_text(",".join(COLUMNS) + "\n")
    with pytest.raises(ValueError, match=r"e\.csv"):
        read_telemetry(empty)


def test_a_last_row_cut_short_by_a_crash_is_dropped_the_rest_read(tmp_path):
    path = tmp_path / "t.csv"
    with TelemetryWriter(TelemetryConfig(), path) as w:
        for i in range(20):
            w.record(_row(i))
    text = path.read_text()
    path.write_text(text[: len(text) - 17])  # the power went off mid-row
    data = read_telemetry(path)
    assert len(data["t_s"]) == 19
    assert data["cycle"][-1] == 18


def test_file_removed_while_running_is_detected_counted_and_reopened(tmp_path):
    import time

    path = tmp_path / "sub" / "t.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=0.05), path)
    w.retry_s = 0.05
    w.open()
    try:
        for i in range(30):
            w.record(_row(i))
        deadline = time.monotonic() + 10.0
        while w.rows_written < 30 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert w.rows_written == 30
        import shutil

        shutil.rmtree(path.parent)  # the whole directory goes (an operator clearing old logs)
        for i in range(30, 200):
            w.record(_row(i))
            if i % 10 == 9:
                time.sleep(0.02)  # let the writer see the loss and reopen
    finally:
        w.close()
    assert w.errors >= 1 and w.rows_dropped >= 30  # the 30 rows in the removed file are lost
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 200
    rows = path.read_text().splitlines()  # a new file, with its header, took over
    assert rows[0] == ",".join(COLUMNS)
    assert len(rows) - 1 == w.rows_written > 0


# --- one writer per file ---------------------------------------------------------------------
def test_a_second_writer_on_the_same_file_is_refused_naming_the_holder(tmp_path):
    import os

    from regenctl.runtime.telemetry.writer import TelemetryBusy

    path = tmp_path / "t.csv"
    first = TelemetryWriter(TelemetryConfig(), path)
    first.open()
    try:
        for i in range(5):
            first.record(_row(i))
        second = TelemetryWriter(TelemetryConfig(), path)
        with pytest.raises(TelemetryBusy, match=f"pid {os.getpid()}"):
            second.open()
        for i in range(5, 10):
            first.record(_row(i))
    finally:
        first.close()
    # the refused writer truncated nothing: every row of the first is there
    assert read_telemetry(path)["cycle"].tolist() == list(range(10))
    again = TelemetryWriter(TelemetryConfig(), path)  # the lock went with close()
    with again:
        again.record(_row(0))
    assert again.rows_written == 1


def test_a_second_process_on_the_same_file_is_refused(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "t.csv"
    code = (
        "import sys\n"
        "from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter\n"
        "w = TelemetryWriter(TelemetryConfig(), sys.argv[1])\n"
        "try:\n"
        "    w.open()\n"
        "except OSError as exc:\n"
        "    print(exc); sys.exit(7)\n"
        "w.close()\n"
    )
    with TelemetryWriter(TelemetryConfig(), path) as w:
        w.record(_row(0))
        proc = subprocess.run(
            [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60
        )
    assert proc.returncode == 7, proc.stderr
    assert "in use by another regenctl" in proc.stdout
    assert len(read_telemetry(path)["cycle"]) == 1


@pytest.mark.parametrize("kind", ["directory", "fifo"])
def test_a_directory_or_fifo_as_telemetry_path_is_refused_without_blocking(tmp_path, kind):
    import os

    path = tmp_path / "t.csv"
    if kind == "directory":
        path.mkdir()
    else:
        os.mkfifo(path)
    w = TelemetryWriter(TelemetryConfig(), path)
    with pytest.raises(OSError):
        w.open()


# --- hostile files for the reader ------------------------------------------------------------
def _write(path, rows, header=True):
    text = (",".join(COLUMNS) + "\n" if header else "") + "".join(
        ",".join(str(c) for c in r) + "\n" for r in rows
    )
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda rows: rows.__setitem__(3, ("x", *rows[3][1:])), "line 5: column 1: not a number"),
        (lambda rows: rows.__setitem__(3, (*rows[3][:1], 1e30, *rows[3][2:])), "cycle"),
        (lambda rows: rows.__setitem__(4, (0.0, *rows[4][1:])), "t_s does not increase"),
        (lambda rows: rows.__setitem__(4, (*rows[4][:1], 2.5, *rows[4][2:])), "whole number"),
        (lambda rows: rows.__setitem__(2, (*rows[2][:5], 1e300, *rows[2][6:])), "out of range"),
        (lambda rows: rows.__setitem__(2, tuple(COLUMNS)), "line 4: repeated header"),
        (lambda rows: rows.__setitem__(2, (*rows[2][:1], 10**12, *rows[2][2:])), "cycle"),
        (lambda rows: rows.__setitem__(2, ("1_0", *rows[2][1:])), "not a plain number"),
        (lambda rows: rows.__setitem__(2, (*rows[2][:22], "inf", *rows[2][23:])), "missed"),
    ],
)
def test_hostile_telemetry_cells_give_a_clear_error_naming_the_line(tmp_path, change, message):
    rows = [_row(i) for i in range(20)]
    change(rows)
    with pytest.raises(ValueError, match=message):
        read_telemetry(_write(tmp_path / "t.csv", rows))


def test_huge_cycle_span_is_refused_before_any_allocation(tmp_path):
    rows = [_row(i) for i in range(20)]
    rows[-1] = (19.0, 2**52, *rows[-1][2:])
    with pytest.raises(ValueError, match="span"):
        read_telemetry(_write(tmp_path / "t.csv", rows))


def test_a_directory_or_device_is_not_read(tmp_path):
    with pytest.raises(ValueError, match="not a regular file"):
        read_telemetry(tmp_path)
    with pytest.raises(ValueError, match="not a regular file"):
        read_telemetry("/dev/zero")  # would never end


def test_nan_cells_are_kept_as_missing_values(tmp_path):
    rows = [_row(i) for i in range(5)]
    rows[2] = (*rows[2][:13], float("nan"), *rows[2][14:])
    data = read_telemetry(_write(tmp_path / "t.csv", rows))
    import math

    assert math.isnan(data["current_a"][2]) and data["current_a"][3] == 3.0


def test_a_stuck_writer_sheds_batches_instead_of_growing_memory(tmp_path):
    import threading

    path = tmp_path / "t.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10), path)
    w.max_queued_rows = 200
    gate = threading.Event()
    real_format = w._format

    def stuck(batch):  # the writer hangs in its first write (a hung file system)
        gate.wait(30)
        return real_format(batch)

    w._format = stuck
    w.open()
    for i in range(5000):
        w.record(_row(i))  # never blocks
    assert w._queue.qsize() * 10 <= 200 + 10  # bounded
    assert w.rows_shed > 4000
    gate.set()
    w.close()
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 5000
    assert w.rows_written == len(path.read_text().splitlines()) - 1 > 0
