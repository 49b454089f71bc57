"""The background CSV writer: every row lands, in order, with header and rotation."""

import csv
import re

import pytest

from regenctl.runtime.telemetry.reader import read_telemetry
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter


def _row(i):
    return tuple(
        float(i)
        if c not in ("cycle", "branch", "health", "fault", "missed")
        else i
        if c == "cycle"
        else i % 100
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


# --- no run is ever overwritten --------------------------------------------------------------
def _run_writer(path, rows, start=0, **cfg):
    w = TelemetryWriter(TelemetryConfig(**cfg), path)
    with w:
        for i in range(start, start + rows):
            w.record(_row(i))
    assert w.error is None, w.error
    return w


def _cycles(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(COLUMNS)
    assert all(len(r) == len(COLUMNS) for r in rows[1:])
    return [int(r[1]) for r in rows[1:]]


def test_a_restart_rotates_the_run_before_aside_and_never_truncates_it(tmp_path):
    path = tmp_path / "run.csv"
    first = _run_writer(path, 300)
    assert first.previous_run is None
    second = _run_writer(path, 50, start=1000)
    assert second.previous_run == tmp_path / "run.1.csv"
    assert _cycles(tmp_path / "run.1.csv") == list(range(300))
    assert _cycles(path) == list(range(1000, 1050))
    third = _run_writer(path, 10, start=2000)
    assert third.previous_run == tmp_path / "run.1.csv"
    assert _cycles(tmp_path / "run.2.csv") == list(range(300))
    assert _cycles(tmp_path / "run.1.csv") == list(range(1000, 1050))


def test_restarts_in_a_loop_keep_the_last_runs_within_keep(tmp_path):
    path = tmp_path / "run.csv"
    for k in range(8):
        _run_writer(path, 5, start=100 * k, keep=3)
    assert sorted(p.name for p in tmp_path.glob("run*.csv")) == [
        "run.1.csv",
        "run.2.csv",
        "run.3.csv",
        "run.csv",
    ]
    assert _cycles(path)[0] == 700 and _cycles(tmp_path / "run.1.csv")[0] == 600
    assert _cycles(tmp_path / "run.3.csv")[0] == 400


@pytest.mark.parametrize("content", [b"", b"t_s,cyc", ",".join(COLUMNS).encode() + b"\n"])
def test_a_file_holding_no_rows_is_reused_not_rotated(tmp_path, content):
    path = tmp_path / "run.csv"
    path.write_bytes(content)
    w = _run_writer(path, 3)
    assert w.previous_run is None
    assert _cycles(path) == [0, 1, 2]
    assert not (tmp_path / "run.1.csv").exists()


def test_a_file_that_is_not_telemetry_is_rotated_aside_not_truncated(tmp_path):
    path = tmp_path / "notes.csv"
    path.write_text("precious,notes\n1,2\n")
    _run_writer(path, 3)
    assert (tmp_path / "notes.1.csv").read_text() == "precious,notes\n1,2\n"


def test_what_a_killed_writer_handed_to_the_os_survives_the_restart(tmp_path):
    import signal
    import subprocess
    import sys

    path = tmp_path / "run.csv"
    code = (
        "import os, sys, time\n"
        "from regenctl.runtime.telemetry.schema import COLUMNS\n"
        "from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter\n"
        "w = TelemetryWriter(TelemetryConfig(batch_rows=10), sys.argv[1])\n"
        "w.open()\n"
        "ints = ('cycle', 'branch', 'health', 'fault', 'missed')\n"
        "for i in range(1234):\n"
        "    w.record(tuple(i if c in ints else float(i) for c in COLUMNS))\n"
        "deadline = time.monotonic() + 60\n"
        "while w.rows_written < 1230 and time.monotonic() < deadline:\n"
        "    time.sleep(0.01)\n"
        "print(w.rows_written, flush=True)\n"
        "os.kill(os.getpid(), 9)\n"  # no close(): the watchdog's SIGABRT/SIGKILL
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    handed_over = int(proc.stdout)
    assert handed_over == 1230  # the last 4 rows never left the control thread's batch
    restarted = _run_writer(path, 20, start=5000)
    assert restarted.previous_run == tmp_path / "run.1.csv"
    assert _cycles(tmp_path / "run.1.csv") == list(range(handed_over))
    assert _cycles(path) == list(range(5000, 5020))


# --- only its own files ----------------------------------------------------------------------
def _victim(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(exist_ok=True)
    victim = elsewhere / "victim.txt"
    victim.write_text("root's file\n")
    return victim


@pytest.mark.parametrize("name", ["run.csv", "run.csv.lock"])
@pytest.mark.parametrize("kind", ["symlink", "hardlink", "fifo"])
def test_a_link_or_fifo_at_the_file_or_lock_is_refused_and_left_alone(tmp_path, name, kind):
    import os

    from hal.files import UnsafePath

    victim = _victim(tmp_path)
    d = tmp_path / "tel"
    d.mkdir()
    planted = d / name
    if kind == "symlink":
        planted.symlink_to(victim)
    elif kind == "hardlink":
        os.link(victim, planted)
    else:
        os.mkfifo(planted)
    before = (victim.stat(), os.lstat(planted))
    w = TelemetryWriter(TelemetryConfig(), d / "run.csv")
    with pytest.raises(UnsafePath, match=re.escape(f"{planted}: ")):
        w.open()
    assert (victim.stat(), os.lstat(planted)) == before
    assert victim.read_text() == "root's file\n"
    assert w._lock_fd is None and w._dir is None  # nothing held after a refusal


def test_a_link_at_a_rotated_name_is_never_written_or_removed(tmp_path):
    import os

    from hal.files import UnsafePath

    victim = _victim(tmp_path)
    path = tmp_path / "run.csv"
    _run_writer(path, 10)
    (tmp_path / "run.2.csv").symlink_to(victim)
    before = os.lstat(tmp_path / "run.2.csv")
    # a start that must rotate the run before: refused as a whole, nothing moved
    with pytest.raises(UnsafePath, match=r"run\.2\.csv: is a symbolic link"):
        TelemetryWriter(TelemetryConfig(keep=3), path).open()
    assert _cycles(path) == list(range(10))
    # in mid-run: the rotation is postponed, reported, and no row is lost
    path.unlink()
    w = TelemetryWriter(TelemetryConfig(keep=3, rotate_mb=0.01, batch_rows=10), path)
    w.retry_s = 0.0
    with w:
        for i in range(300):  # about 6 files' worth
            w.record(_row(i))
    assert isinstance(w.error, UnsafePath) and w.errors >= 1
    assert os.lstat(tmp_path / "run.2.csv") == before and victim.read_text() == "root's file\n"
    rows = sum(len(_cycles(p)) for p in tmp_path.glob("run*.csv") if not p.is_symlink())
    assert rows == w.rows_written == 300


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="needs chown (root)")
def test_in_a_sticky_shared_directory_another_users_files_are_refused(tmp_path):
    import os

    from hal.files import UnsafePath

    shared = tmp_path / "tmp"
    shared.mkdir()
    shared.chmod(0o1777)
    victim = _victim(tmp_path)
    link = shared / "run.csv"
    link.symlink_to(victim)
    os.lchown(link, 4242, 4242)
    with pytest.raises(UnsafePath, match="symbolic link"):
        TelemetryWriter(TelemetryConfig(), link).open()
    link.unlink()
    theirs = shared / "run.csv"
    theirs.write_text("their rows\n")
    os.chown(theirs, 4242, 4242)
    with pytest.raises(UnsafePath, match="owned by uid 4242 in the shared directory"):
        TelemetryWriter(TelemetryConfig(), theirs).open()
    assert theirs.read_text() == "their rows\n" and victim.read_text() == "root's file\n"
    theirs.unlink()
    _run_writer(theirs, 5)  # our own file there is fine
    assert _cycles(theirs) == list(range(5))


def test_check_config_refuses_what_the_writer_would_refuse(tmp_path):
    from regenctl.runtime.telemetry.writer import check_telemetry_path

    victim = _victim(tmp_path)
    (tmp_path / "run.1.csv").symlink_to(victim)
    with pytest.raises(OSError, match=r"run\.1\.csv: is a symbolic link"):
        check_telemetry_path(tmp_path / "run.csv", keep=5)
    check_telemetry_path(tmp_path / "run.csv", keep=0)  # that name is never touched then
    check_telemetry_path(tmp_path / "new" / "dir" / "run.csv", keep=5)  # made at start
    assert not (tmp_path / "new").exists()


# --- the lock follows the file -----------------------------------------------------------------
def _wait(cond, timeout=30.0):
    import time

    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(0.01)


def test_a_directory_removed_mid_run_is_recreated_with_its_lock(tmp_path):
    import shutil

    from regenctl.runtime.telemetry.writer import TelemetryBusy

    path = tmp_path / "tel" / "run.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=0.02), path)
    w.open()
    try:
        for i in range(50):
            w.record(_row(i))
        _wait(lambda: w.rows_written == 50)
        shutil.rmtree(path.parent)
        _wait(lambda: path.exists() and (path.parent / "run.csv.lock").exists())
        second = TelemetryWriter(TelemetryConfig(), path)
        with pytest.raises(TelemetryBusy):
            second.open()  # the recreated file is locked: no second daemon on it
        for i in range(50, 120):
            w.record(_row(i))
    finally:
        w.close()
    assert w.rows_dropped == 50  # the rows in the removed file
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 120
    assert _cycles(path) == list(range(50, 120)) and w.rows_written == 70


def test_a_second_writer_that_took_the_recreated_path_keeps_it(tmp_path):
    import shutil

    from regenctl.runtime.telemetry.writer import TelemetryBusy

    path = tmp_path / "tel" / "run.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=60.0), path)
    w.retry_s = 0.0
    w.open()
    second = None
    try:
        for i in range(20):
            w.record(_row(i))
        _wait(lambda: w.rows_written == 20)
        shutil.rmtree(path.parent)
        second = TelemetryWriter(TelemetryConfig(batch_rows=10), path)
        second.open()  # before the first noticed: it got the path
        for i in range(1000, 1100):
            second.record(_row(i))
        w.check_s = 0.0  # the first checks its file from now on
        for i in range(20, 60):
            w.record(_row(i))
    finally:
        w.close()
        if second is not None:
            second.close()
    assert isinstance(w.error, TelemetryBusy)
    assert _cycles(path) == list(range(1000, 1100))  # not one row of the first in it
    assert second.rows_written == 100 and w.rows_written == 0
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 60


def test_a_removed_lock_file_is_taken_again(tmp_path):
    import os

    from regenctl.runtime.telemetry.writer import TelemetryBusy

    path = tmp_path / "run.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=5, flush_interval_s=0.02), path)
    w.open()
    try:
        (tmp_path / "run.csv.lock").unlink()
        w.record(_row(0))
        lock = tmp_path / "run.csv.lock"
        # the writer creates the lock, then writes its PID into it: wait for the PID, not the name
        _wait(lambda: lock.exists() and lock.read_text().strip() == str(os.getpid()))
        with pytest.raises(TelemetryBusy):
            TelemetryWriter(TelemetryConfig(), path).open()
    finally:
        w.close()
    assert _cycles(path) == [0]


# --- rows whole, or not at all -----------------------------------------------------------------
class _Disk:
    """A fault-injecting pwrite: ``room`` bytes more fit, then ENOSPC (after a short write)."""

    def __init__(self, room):
        self.room = room

    def __call__(self, fd, data, offset):
        import errno
        import os

        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = os.pwrite(fd, bytes(data[: self.room]), offset)
        self.room -= n
        return n


def _complete_rows(path):
    text = path.read_bytes().decode()
    lines = text.split("\n")
    assert lines[-1] == "", "a torn row at the end of the file"
    body = lines[1:-1]
    assert all(line.count(",") == len(COLUMNS) - 1 for line in body), "a glued or torn row"
    return [int(line.split(",")[1]) for line in body]


def test_a_full_disk_leaves_no_torn_row_and_the_count_is_the_complete_rows(tmp_path):
    path = tmp_path / "run.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=60.0), path)
    w.retry_s = 0.0
    disk = _Disk(5000)  # the header and some rows, then full in the middle of a row
    w._pwrite = disk
    w.open()
    for i in range(100):
        w.record(_row(i))
    _wait(lambda: w.errors >= 1 and w._queue.qsize() == 0)
    disk.room = 10**9  # space comes back
    for i in range(100, 200):
        w.record(_row(i))
    w.close()
    cycles = _complete_rows(path)
    assert len(cycles) == w.rows_written
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 200
    assert cycles == sorted(cycles) and cycles[-1] == 199
    assert len(read_telemetry(path)["cycle"]) == w.rows_written


def _tmpfs(tmp_path, size):
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip()}")
    return mnt


def _umount(mnt):
    import subprocess

    subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="mounts a tmpfs (root)")
def test_on_a_real_full_file_system_rows_stay_whole_and_resume_when_space_returns(tmp_path):
    import os

    mnt = _tmpfs(tmp_path, "128k")
    try:
        filler = mnt / "filler"
        with open(filler, "wb") as f:  # leave about 20 kB: the telemetry fills it
            f.write(b"\0" * (os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize - 20_000))
        path = mnt / "tel" / "run.csv"
        w = TelemetryWriter(TelemetryConfig(batch_rows=7, flush_interval_s=60.0), path)
        w.retry_s = 0.0
        w.open()
        for i in range(400):  # ~90 kB of rows: the disk fills part way
            w.record(_row(i))
        _wait(lambda: w._queue.qsize() == 0 and w.errors >= 1)
        assert "No space left" in str(w.error)
        filler.unlink()  # space returns
        for i in range(400, 500):
            w.record(_row(i))
        w.close()
        cycles = _complete_rows(path)
        assert len(cycles) == w.rows_written and cycles[-1] == 499
        assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == 500
        assert len(read_telemetry(path)["cycle"]) == w.rows_written
    finally:
        _umount(mnt)


def test_the_reader_skips_a_torn_last_row_with_a_warning(tmp_path):
    path = tmp_path / "t.csv"
    _run_writer(path, 20)
    text = path.read_text()
    path.write_text(text[:-17])
    said = []
    data = read_telemetry(path, warn=said.append)
    assert len(data["cycle"]) == 19
    assert len(said) == 1 and said[0].startswith(f"{path}: line 21: last row cut short")


def test_a_torn_row_in_the_middle_is_an_error_naming_its_line(tmp_path):
    path = tmp_path / "t.csv"
    _run_writer(path, 20)
    lines = path.read_text().splitlines(keepends=True)
    lines[5] = lines[5][:40]  # a torn row with the next one glued to it
    path.write_text("".join(lines))
    with pytest.raises(ValueError, match=r"t\.csv: line 6: .* cells, expected 24"):
        read_telemetry(path)


def test_analyze_warns_of_a_torn_last_row_and_reads_the_rest(tmp_path, capsys):
    import math

    from regenctl.cli import main

    path = tmp_path / "t.csv"
    with TelemetryWriter(TelemetryConfig(), path) as w:  # 10 s of a plausible record
        for k in range(1000):
            t = 0.01 * k
            vals = dict.fromkeys(COLUMNS, 0.0)
            vals.update(t_s=t, cycle=k, re_cmd_ohm=10.0, current_a=0.1, voltage_v=1.0)
            vals.update(seat_acc_mps2=0.5 * math.sin(9.4 * t), base_acc_mps2=math.sin(9.4 * t))
            w.record(tuple(int(vals[c]) if c in ("cycle",) else vals[c] for c in COLUMNS))
    path.write_text(path.read_text()[:-5])
    assert main(["analyze", str(path), "--json"]) == 0
    err = capsys.readouterr().err
    assert f"warning: {path}: line 1001: last row cut short" in err


def test_a_file_cut_short_by_someone_else_is_started_again_not_padded(tmp_path):
    path = tmp_path / "run.csv"
    w = TelemetryWriter(TelemetryConfig(batch_rows=10, flush_interval_s=0.0), path)
    w.open()
    try:
        for i in range(30):
            w.record(_row(i))
        _wait(lambda: w.rows_written == 30)
        with open(path, "r+b") as f:  # an operator empties the file: `: > run.csv`
            f.truncate(0)
        for i in range(30, 50):
            w.record(_row(i))
    finally:
        w.close()
    assert b"\0" not in path.read_bytes()
    assert _cycles(path) == list(range(30, 50))
    assert w.rows_written == 20 and w.rows_dropped == 30
