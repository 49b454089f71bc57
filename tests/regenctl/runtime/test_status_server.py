"""The status socket: permissions, one JSON answer per connection, and clients that misbehave
(garbage, never reading, too many at once) do not stop it from answering the next one."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from regenctl.runtime.service import status as dmod
from regenctl.runtime.service.status import StatusServer, read_status

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def server(tmp_path):
    calls = []

    def render():
        calls.append(1)
        return {"mode": "control", "n": len(calls)}

    s = StatusServer(tmp_path / "run" / "status.sock", render, max_clients=4)
    s.start()
    yield s
    s.stop()


def test_answers_json_and_the_socket_is_0660(server):
    assert read_status(server.path)["mode"] == "control"
    assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o660
    assert stat.S_ISSOCK(os.stat(server.path).st_mode)


def test_garbage_from_a_client_is_ignored(server):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:
        c.settimeout(5)
        c.connect(str(server.path))
        c.sendall(b"\xff\x00GET / HTTP/1.1\r\n" * 1000)  # the server reads until we close
        data = b""
        while chunk := c.recv(65536):
            data += chunk
    assert json.loads(data)["mode"] == "control"
    assert read_status(server.path)["mode"] == "control"


def test_idle_clients_are_refused_beyond_the_slots_then_timed_out(server, monkeypatch):
    monkeypatch.setattr(dmod, "STATUS_SEND_TIMEOUT_S", 0.2)
    idle = []
    for _ in range(6):  # more than max_clients (4), never reading nor closing
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.connect(str(server.path))
        idle.append(c)
    doc = None
    busy = []
    for _ in range(200):  # told "busy" while the slots are held, served once they time out
        doc = read_status(server.path)
        if "mode" in doc:
            break
        busy.append(doc["error"])
        time.sleep(0.05)
    assert doc is not None and doc["mode"] == "control"
    assert busy and busy[0].startswith("busy: the daemon serves 4 status clients")
    assert server.refused >= 2  # the two beyond the slots at least
    for c in idle:
        c.close()


def test_a_client_that_never_reads_a_large_answer_is_dropped(tmp_path, monkeypatch):
    monkeypatch.setattr(dmod, "STATUS_SEND_TIMEOUT_S", 0.2)
    big = {"pad": "x" * 4_000_000}
    s = StatusServer(tmp_path / "status.sock", lambda: big, max_clients=1)
    s.start()
    try:
        stuck = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stuck.connect(str(s.path))  # takes the only slot and never reads
        doc = None
        for _ in range(200):  # dropped after the send timeout; then this one is served
            doc = read_status(s.path, timeout_s=10, max_bytes=8_000_000)
            if "pad" in doc:
                break
            time.sleep(0.05)
        assert doc is not None and len(doc["pad"]) == 4_000_000
        stuck.close()
    finally:
        s.stop()


def test_stop_removes_the_socket_file(tmp_path):
    s = StatusServer(tmp_path / "status.sock", lambda: {}, max_clients=1)
    s.start()
    s.stop()
    assert not (tmp_path / "status.sock").exists()


def test_status_client_prints_json_and_text(tmp_path):
    s = StatusServer(
        tmp_path / "status.sock",
        lambda: {
            "pid": 1234,
            "mode": "control",
            "law": "hinf:4600.0,-600.0",
            "health": {"deflection": "OK"},
            "re_ohm": 12.5,
            "power_w": 1.25,
            "energy_j": 3.5,
            "faults": {},
            "realtime": {"policy": "SCHED_OTHER", "degraded": []},
        },
        max_clients=2,
    )
    s.start()
    try:
        run = [sys.executable, "-m", "regenctl.cli.status", "--socket", str(s.path)]
        out = subprocess.run([*run, "--json"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["re_ohm"] == 12.5
        out = subprocess.run(run, capture_output=True, text=True, timeout=60)
        assert "mode" in out.stdout and "12.5" in out.stdout and "hinf" in out.stdout
    finally:
        s.stop()
    out = subprocess.run(
        [sys.executable, "-m", "regenctl.cli.status", "--socket", str(tmp_path / "none.sock")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1 and out.stderr.startswith("error: ")


def test_non_finite_numbers_and_a_failing_render_still_give_json(tmp_path):
    docs = [{"hal": {"sensors": {"age_s": float("nan"), "x": (1.0, float("inf"))}}}]

    def render():
        if not docs:
            raise RuntimeError("backend bug")
        return docs.pop()

    s = StatusServer(tmp_path / "status.sock", render, max_clients=2)
    s.start()
    try:
        assert read_status(s.path)["hal"]["sensors"] == {"age_s": None, "x": [1.0, None]}
        time.sleep(dmod.STATUS_RENDER_INTERVAL_S * 1.5)  # past the cache: render again
        assert read_status(s.path) == {"error": "RuntimeError: backend bug"}
    finally:
        s.stop()


def test_a_client_that_half_closes_still_gets_its_answer(server):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:
        c.settimeout(5)
        c.connect(str(server.path))
        c.shutdown(socket.SHUT_WR)  # "I send nothing": EOF for the server at once
        data = b""
        while chunk := c.recv(65536):
            data += chunk
    assert json.loads(data)["mode"] == "control"


def test_a_second_server_never_takes_over_a_live_socket(server, tmp_path):
    second = StatusServer(server.path, lambda: {"mode": "impostor"}, max_clients=1)
    with pytest.raises(OSError, match=r"another regenctl .*serves this status socket"):
        second.start()
    assert read_status(server.path)["mode"] == "control"  # the first still answers
    second.stop()  # stopping what never started removes nothing
    assert read_status(server.path)["mode"] == "control"


def test_a_stale_socket_is_replaced_and_one_answered_by_another_process_is_left(tmp_path):
    path = tmp_path / "run" / "status.sock"
    path.parent.mkdir(mode=0o700)
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # a socket file nobody listens on: the last daemon died
    s = StatusServer(path, lambda: {"mode": "control"}, max_clients=1)
    s.start()
    assert read_status(path)["mode"] == "control"
    s.stop()
    live = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    live.bind(str(path))
    live.listen(1)  # something (without the lock) answers there
    try:
        with pytest.raises(OSError, match="a daemon answers on this status socket"):
            StatusServer(path, lambda: {}, max_clients=1).start()
        assert stat.S_ISSOCK(os.lstat(path).st_mode)  # left in place
    finally:
        live.close()


def test_stop_removes_only_the_socket_it_created(tmp_path):
    path = tmp_path / "status.sock"
    s = StatusServer(path, lambda: {}, max_clients=1)
    s.start()
    os.unlink(path)
    other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    other.bind(str(path))  # someone else's socket at the name now
    s.stop()
    assert stat.S_ISSOCK(os.lstat(path).st_mode)  # not removed: not the inode it made
    other.close()


@pytest.mark.parametrize("kind", ["symlink", "world-writable", "other-owner", "plain-file"])
def test_an_unsafe_runtime_directory_is_refused_with_a_line_naming_it(tmp_path, kind):
    target = tmp_path / "target"
    target.mkdir(mode=0o700)
    d = tmp_path / "regenctl-0"
    if kind == "symlink":
        d.symlink_to(target)  # ours, in a directory only we write: followed only if trusted
        shared = tmp_path / "shared"
        shared.mkdir()
        os.chmod(shared, 0o1777)
        d = shared / "regenctl-0"
        d.symlink_to(target)
        os.lchown(d, 12345, 12345)  # planted by another user in a sticky directory
    elif kind == "world-writable":
        d.mkdir()
        os.chmod(d, 0o777)
    elif kind == "other-owner":
        d.mkdir(mode=0o700)
        os.chown(d, 12345, 12345)
    else:
        d.write_text("")
    if os.geteuid() != 0 and kind in ("symlink", "other-owner"):
        pytest.skip("needs root to make another user's entry")
    s = StatusServer(d / "status.sock", lambda: {}, max_clients=1)
    with pytest.raises(OSError) as err:
        s.start()
    assert "regenctl-0" in str(err.value)
    assert not (target / "status.sock").exists()  # nothing created through the link
    s.stop()


def test_a_missing_runtime_directory_is_created_private(tmp_path):
    s = StatusServer(tmp_path / "new" / "status.sock", lambda: {}, max_clients=1)
    s.start()
    try:
        assert stat.S_IMODE(os.stat(tmp_path / "new").st_mode) == 0o700
    finally:
        s.stop()
