"""The event log never stops or stalls its caller: dead pipe, full device, stuck reader."""

import json
import os

import pytest

from regenctl.runtime import log as rlog


@pytest.fixture(autouse=True)
def _reset():
    yield
    rlog.shutdown(0.5)


def test_lines_reach_the_descriptor(tmp_path):
    path = tmp_path / "events.log"
    logger = rlog.configure("info", "json", str(path))
    logger.info("hello", n=1)
    logger.debug("hidden")
    rlog.shutdown()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [x["event"] for x in lines] == ["hello"]
    assert lines[0]["n"] == 1


def test_a_dead_pipe_is_counted_not_raised():
    r, w = os.pipe()
    os.close(r)  # the reader went away: every write gets EPIPE
    sink = rlog.LogSink(w, owns_fd=True)
    for i in range(50):
        sink.write(f"line {i}")
    assert sink.close()
    assert sink.lines_written == 0
    assert sink.dropped == 50
    assert sink.errors >= 50
    assert "BrokenPipeError" in (sink.last_error or "")


def test_dev_full_is_counted_not_raised():
    fd = os.open("/dev/full", os.O_WRONLY)
    sink = rlog.LogSink(fd, owns_fd=True)
    sink.write("x")
    assert sink.close()
    assert sink.dropped == 1
    assert "No space" in (sink.last_error or "")


def test_a_stuck_reader_fills_the_queue_and_lines_are_dropped_without_blocking():
    r, w = os.pipe()  # nobody reads: the pipe (64 kB) fills and os.write blocks in the writer
    sink = rlog.LogSink(w, max_lines=10)
    line = "x" * 4000
    for _ in range(200):  # 800 kB: far more than the pipe and the queue hold
        sink.write(line)  # must return at once every time
    assert sink.dropped_full > 100
    # the reader comes back: what was queued gets through, preceded by the drop report
    import time

    os.set_blocking(r, False)
    text = b""
    end = time.monotonic() + 10
    while b"log_lines_dropped" not in text and time.monotonic() < end:
        try:
            text += os.read(r, 1 << 16)
        except BlockingIOError:
            time.sleep(0.005)
    assert b"log_lines_dropped" in text
    assert sink.close(2.0)
    os.close(r)
    os.close(w)


def test_drops_are_reported_once_the_sink_works_again(tmp_path):
    path = tmp_path / "a.log"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    sink = rlog.LogSink(fd, max_lines=1000)
    sink.dropped_full = 7  # as if 7 lines had been lost while the reader was stuck
    sink.write('{"event": "after"}')
    assert sink.close()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[0]["event"] == "log_lines_dropped" and lines[0]["lines"] == 7
    assert lines[1]["event"] == "after"
    os.close(fd)


def test_log_drops_counts_the_configured_sink():
    r, w = os.pipe()
    os.close(r)

    class Stream:
        def fileno(self):
            return w

        def flush(self):
            pass

    logger = rlog.configure("info", "json", stream=Stream())
    for _ in range(5):
        logger.info("lost")
    rlog.shutdown()
    os.close(w)
    assert rlog.log_drops() == 0  # after shutdown there is no sink
    # counted while it ran: configure again and check the live counter
    r, w = os.pipe()
    os.close(r)
    Stream.fileno = lambda self: w
    logger = rlog.configure("info", "json", stream=Stream())
    logger.warning("lost")
    rlog.current_sink().close()
    assert rlog.log_drops() == 1
    os.close(w)


def test_a_log_file_that_is_a_directory_is_refused(tmp_path):
    with pytest.raises(OSError):
        rlog.configure("info", "json", str(tmp_path))


def test_a_fifo_as_log_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OSError):  # no reader: ENXIO from the non-blocking open
        rlog.configure("info", "json", str(fifo))


def test_a_value_that_cannot_be_rendered_costs_its_details_not_the_caller(tmp_path):
    class Hostile:
        def __repr__(self):
            raise RuntimeError("no repr")

    path = tmp_path / "e.log"
    logger = rlog.configure("info", "json", str(path))
    logger.warning("fault", value=Hostile())  # must not raise into the control loop
    rlog.shutdown()
    line = json.loads(path.read_text())
    assert line["event"] == "fault" and line["render_error"] == "RuntimeError"


def test_a_log_file_planted_as_a_link_is_refused_and_its_target_left_alone(tmp_path) -> None:
    """logging.path is one of the daemon's own files: a link planted at it is never followed."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    link = tmp_path / "logs" / "regenctl.log"
    link.parent.mkdir()
    os.symlink(victim, link)
    with pytest.raises(OSError, match="symbolic link"):
        rlog.open_log_file(str(link))
    assert victim.read_text() == "keep me\n"
    fresh = tmp_path / "new" / "deeper" / "regenctl.log"
    fd = rlog.open_log_file(str(fresh))
    try:
        os.write(fd, b"line\n")
    finally:
        os.close(fd)
    assert fresh.read_text() == "line\n"


def test_a_librarys_warning_is_a_json_event_not_a_plain_line(tmp_path):
    """python-can, pyserial and numba log through ``logging``: their warnings become
    ``library_log`` events in the same JSON sink; their info chatter is not logged."""
    import logging

    path = tmp_path / "events.log"
    rlog.configure("info", "json", str(path))
    logging.getLogger("can.interfaces.udp_multicast").warning("socket %s lost", "eth0")
    logging.getLogger("can").info("chatter")
    # a mismatched format and arguments: still a line (emitted directly: pytest's own capture
    # handler on the root logger raises on it first)
    bad = logging.LogRecord("serial", logging.ERROR, __file__, 1, "bad %d args", ("x",), None)
    next(h for h in logging.getLogger().handlers if isinstance(h, rlog.StdlibBridge)).handle(bad)
    try:
        raise OSError(5, "I/O error")
    except OSError:
        logging.getLogger("foxglove").exception("send failed")
    rlog.shutdown()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [(x["event"], x["level"], x["logger"]) for x in lines] == [
        ("library_log", "warning", "can.interfaces.udp_multicast"),
        ("library_log", "error", "serial"),
        ("library_log", "error", "foxglove"),
    ]
    assert lines[0]["message"] == "socket eth0 lost"
    assert "bad %d args" in lines[1]["message"]
    assert "OSError: [Errno 5] I/O error" in lines[2]["exc"]
    bridges = [h for h in logging.getLogger().handlers if isinstance(h, rlog.StdlibBridge)]
    assert len(bridges) == 1  # configure again: still one
