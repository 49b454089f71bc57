"""The native journal protocol against a datagram socket standing in for journald, and the event
log under journald: each event one entry with its priority, identifier and fields."""

from __future__ import annotations

import json
import os
import socket
import struct

import pytest

from regenctl.runtime import journal, log


def parse_entry(data: bytes) -> dict[str, bytes]:
    """journald's side of the protocol: KEY=value lines, or KEY\\n<u64 le length><bytes>\\n."""
    out: dict[str, bytes] = {}
    i = 0
    while i < len(data):
        nl = data.index(b"\n", i)
        line = data[i:nl]
        if b"=" in line:
            k, v = line.split(b"=", 1)
            out[k.decode()] = v
            i = nl + 1
        else:
            (n,) = struct.unpack("<Q", data[nl + 1 : nl + 9])
            out[line.decode()] = data[nl + 9 : nl + 9 + n]
            assert data[nl + 9 + n : nl + 10 + n] == b"\n"
            i = nl + 10 + n
    return out


@pytest.fixture
def journald(tmp_path, monkeypatch):
    path = tmp_path / "journal.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(5)
    monkeypatch.setattr(journal, "JOURNAL_SOCKET", str(path))
    monkeypatch.setattr(journal, "_SHARED", None)
    yield s
    s.close()


def entries(sock, n: int) -> list[dict[str, bytes]]:
    return [parse_entry(sock.recv(1 << 20)) for _ in range(n)]


def test_an_entry_has_message_priority_identifier_and_each_field(journald):
    js = journal.JournalSocket()
    fields = {
        "event": "fault",
        "fault": "read_error",
        "t_s": 1.5,
        "detail": "two\nlines",
        "_hidden": 1,
        "message": "x",
        "nested": {"a": [1, 2]},
        "2nd": True,
    }
    assert js.send('{"event": "fault"}', "warning", fields)
    (e,) = entries(journald, 1)
    assert e["MESSAGE"] == b'{"event": "fault"}' and e["PRIORITY"] == b"4"
    assert e["SYSLOG_IDENTIFIER"] == b"regenctl"
    assert e["EVENT"] == b"fault" and e["FAULT"] == b"read_error" and e["T_S"] == b"1.5"
    assert e["DETAIL"] == b"two\nlines"  # binary-safe form for a newline
    assert e["HIDDEN"] == b"1"  # never a trusted _FIELD
    assert e["REGENCTL_MESSAGE"] == b"x"  # the journal's own names are not overwritten
    assert json.loads(e["NESTED"]) == {"a": [1, 2]} and e["F_2ND"] == b"true"


@pytest.mark.parametrize(
    ("level", "prio"), [("error", b"3"), ("warning", b"4"), ("info", b"6"), ("debug", b"7")]
)
def test_levels_map_to_syslog_priorities(journald, level, prio):
    journal.JournalSocket().send("{}", level)
    assert entries(journald, 1)[0]["PRIORITY"] == prio


def test_an_entry_too_large_for_a_datagram_goes_in_a_memfd(journald):
    js = journal.JournalSocket()
    big = "x" * (4 << 20)
    assert js.send(json.dumps({"event": "config", "blob": big}), "info", {"event": "config"})
    msg, anc, _flags, _addr = journald.recvmsg(1 << 16, socket.CMSG_SPACE(4))
    assert msg == b"" and anc and anc[0][1] == socket.SCM_RIGHTS
    fd = struct.unpack("i", anc[0][2][:4])[0]
    data = os.pread(fd, 8 << 20, 0)
    os.close(fd)
    e = parse_entry(data)
    assert e["EVENT"] == b"config" and len(e["MESSAGE"]) > 4 << 20


def test_under_journald_only_when_journal_stream_names_this_stderr(tmp_path):
    f = open(tmp_path / "stderr", "w")  # noqa: SIM115
    st = os.fstat(f.fileno())
    assert journal.under_journald(f.fileno(), {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
    assert not journal.under_journald(f.fileno(), {"JOURNAL_STREAM": f"{st.st_dev}:1"})
    assert not journal.under_journald(f.fileno(), {"JOURNAL_STREAM": "junk"})
    assert not journal.under_journald(f.fileno(), {})
    f.close()


def test_the_event_log_under_journald_sends_entries_not_lines(journald, tmp_path, monkeypatch):
    f = open(tmp_path / "stderr", "w")  # noqa: SIM115
    st = os.fstat(f.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    lg = log.configure("debug", "json", stream=f)
    lg.error("reload_rejected", error="error: c.yaml: control.gains: expected 2 numbers, got 3")
    lg.warning("overrun", lateness_us=12000.5)
    lg.info("stats", cycles=100)
    lg.debug("detail", x=1)
    log.shutdown()
    got = entries(journald, 4)
    assert [e["PRIORITY"] for e in got] == [b"3", b"4", b"6", b"7"]
    assert got[0]["EVENT"] == b"reload_rejected" and b"control.gains" in got[0]["ERROR"]
    assert json.loads(got[1]["MESSAGE"])["lateness_us"] == 12000.5  # MESSAGE: the JSON line
    f.close()
    assert (tmp_path / "stderr").read_text() == ""  # nothing went to the stream


def test_text_lines_under_journald_become_json_entries_at_their_level(journald):
    js = journal.JournalSocket()
    err = journal.JournalText(js, "error", "error", 2)
    err.write("error: /etc/regenctl/regenctl.yaml: control.gains: expected 2 numbers, got 3\n")
    err.write("warning: no --config given\n")
    out = journal.JournalText(js, "info", "run_summary", 1)
    out.write(json.dumps({"cycles": 10, "telemetry_rows": 10}) + "\n")
    e1, e2, e3 = entries(journald, 3)
    assert e1["PRIORITY"] == b"3" and json.loads(e1["MESSAGE"])["event"] == "error"
    assert b"control.gains" in e1["MESSAGE"]
    assert e2["PRIORITY"] == b"4"
    assert e3["EVENT"] == b"run_summary" and e3["TELEMETRY_ROWS"] == b"10"
