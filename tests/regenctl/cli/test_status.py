"""`regenctl status` against hostile status servers: whatever a socket sends (not JSON, a list,
deep nesting, wrong types, escape sequences, a trickle, a gigabyte, nothing), the client prints a
document or one `error:` line, within its deadline, never a traceback, never a control character;
and it finds the daemon where the service put it, naming every place it looked when none answers.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from regenctl.cli import status

GOOD = {"pid": 42, "mode": "control", "cycles": 10, "health": {"deflection": "OK"}}


class Hostile:
    """A status server in a thread that does ``behave(conn)`` with each connection."""

    def __init__(self, path, behave):
        self.path = str(path)
        self.behave = behave
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(self.path)
        self.sock.listen(8)
        self.sock.settimeout(0.1)
        self.stop = False
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stop:
            try:
                c, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            threading.Thread(target=self._one, args=(c,), daemon=True).start()

    def _one(self, c):
        try:
            self.behave(c, self)
        except OSError:
            pass
        finally:
            c.close()

    def close(self):
        self.stop = True
        self.thread.join(2)
        self.sock.close()
        os.unlink(self.path)


def ask(path, *extra, timeout="0.5"):
    return status.main(["--socket", str(path), "--timeout", timeout, *extra])


def sends(data: bytes):
    return lambda c, _s: c.sendall(data)


def check_output(capsys, code):
    out, err = capsys.readouterr()
    for text in (out, err):
        assert "Traceback" not in text
        assert all(ch.isprintable() or ch == "\n" for ch in text), repr(text[:200])
    if code == 0:
        assert err == "" and out
    else:
        assert code == 1 and err.count("\n") == 1 and err.startswith("error: "), err
    return out, err


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=10), children, max_size=4)
    ),
    max_leaves=20,
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    answer=st.one_of(
        json_values.map(lambda v: json.dumps(v).encode()),
        st.binary(max_size=200),
        st.dictionaries(st.sampled_from(sorted(status._FIELDS)), json_values, max_size=6).map(
            lambda d: json.dumps({"pid": 1, "mode": "control", **d}).encode()
        ),
        st.text(max_size=50).map(
            lambda t: json.dumps({**GOOD, "law": "\x1b[2J\x1b]0;pwned\x07" + t}).encode()
        ),
    ),
    as_json=st.booleans(),
)
def test_any_answer_gives_a_document_or_one_error_line(tmp_path_factory, capsys, answer, as_json):
    path = tmp_path_factory.mktemp("s") / "status.sock"
    srv = Hostile(path, sends(answer))
    try:
        code = ask(path, *(["--json"] if as_json else []))
    finally:
        srv.close()
    out, _ = check_output(capsys, code)
    if code == 0 and as_json:
        doc = json.loads(out)
        assert isinstance(doc, dict) and "pid" in doc and "mode" in doc


@pytest.mark.parametrize(
    ("name", "answer", "says"),
    [
        ("list", b"[1,2]", "a list, not a status document"),
        ("string", b'"hello"', "a string, not a status document"),
        ("number", b"123", "a number, not a status document"),
        ("null", b"null", "null, not a status document"),
        ("deep", b"[" * 100000 + b"]" * 100000, "nests too deeply"),
        ("deep-object", b'{"pid":1,"mode":"x","a":' + b"[" * 50 + b"]" * 50 + b"}", "deeper"),
        ("nan", b'{"pid": 1, "mode": "control", "u_n": NaN}', "NaN is not a number"),
        ("huge-float", b'{"pid": 1, "mode": "control", "u_n": 1e999}', "out of range"),
        ("huge-int", b'{"pid": 1' + b"0" * 5000 + b', "mode": "x"}', "not a JSON document"),
        ("types", b'{"pid": "1", "mode": "control"}', "pid: expected an integer, got a string"),
        ("bool-int", b'{"pid": true, "mode": "control"}', "pid: expected an integer"),
        ("not-ours", b'{"hello": 1}', "no 'pid'"),
        ("busy", b'{"error": "busy: the daemon serves 8 status clients"}', "the daemon says: busy"),
        ("empty", b"", "empty answer"),
        ("binary", b"\xff\xfe\x00", "not UTF-8"),
    ],
)
def test_hostile_answers_give_one_clear_error_line(tmp_path, capsys, name, answer, says):
    srv = Hostile(tmp_path / "status.sock", sends(answer))
    try:
        code = ask(srv.path)
    finally:
        srv.close()
    _, err = check_output(capsys, code)
    assert code == 1 and says in err, err


def test_a_trickling_server_is_cut_off_at_the_deadline(tmp_path, capsys):
    def trickle(c, s):
        for b in json.dumps(GOOD).encode():
            if s.stop:
                return
            c.sendall(bytes([b]))
            time.sleep(0.3)

    srv = Hostile(tmp_path / "status.sock", trickle)
    t0 = time.monotonic()
    try:
        code = ask(srv.path, timeout="1")
    finally:
        srv.close()
    assert time.monotonic() - t0 < 5
    _, err = check_output(capsys, code)
    assert "no complete answer within 1 s" in err


def test_a_gigabyte_answer_is_refused_at_the_size_cap(tmp_path, capsys):
    def flood(c, s):
        chunk = b"[" + b"1," * 32768
        sent = 0
        while not s.stop and sent < 1 << 30:
            c.sendall(chunk)
            sent += len(chunk)

    srv = Hostile(tmp_path / "status.sock", flood)
    try:
        code = ask(srv.path, timeout="20")
    finally:
        srv.close()
    _, err = check_output(capsys, code)
    assert "larger than 1048576 bytes" in err


def test_a_server_that_half_closes_without_answering_and_one_that_never_answers(tmp_path, capsys):
    srv = Hostile(tmp_path / "a.sock", lambda c, s: c.shutdown(socket.SHUT_WR) or time.sleep(1))
    try:
        assert ask(srv.path) == 1
    finally:
        srv.close()
    assert "empty answer" in check_output(capsys, 1)[1]
    srv = Hostile(tmp_path / "b.sock", lambda c, s: time.sleep(2))
    try:
        assert ask(srv.path) == 1
    finally:
        srv.close()
    assert "no complete answer within 0.5 s" in check_output(capsys, 1)[1]


def args_for(**kw):
    ns = argparse.Namespace(socket=None, config=None, json=False, watch=None, timeout=0.5)
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_it_looks_in_the_service_places_in_order_and_names_them_all(monkeypatch):
    env = {"RUNTIME_DIRECTORY": "/run/a:/run/b", "XDG_RUNTIME_DIR": "/run/user/7"}
    got = [p for p, _ in status.candidates(args_for(), env)]
    uid = os.getuid()
    assert got == [
        "/run/a/status.sock",
        "/run/b/status.sock",
        "/run/regenctl/status.sock",
        "/run/user/7/regenctl/status.sock",
        f"/tmp/regenctl-{uid}/status.sock",
    ]
    assert [p for p, _ in status.candidates(args_for(socket="/x.sock"), env)] == ["/x.sock"]


def test_the_first_place_that_answers_is_used_and_an_error_lists_every_place(
    tmp_path, capsys, monkeypatch
):
    run_dir = tmp_path / "run"
    run_dir.mkdir(mode=0o750)
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(run_dir))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    monkeypatch.setattr(status, "candidates", _with_fake_tmp(status.candidates, tmp_path))
    assert status.run(args_for()) == 1
    _, err = check_output(capsys, 1)
    for place in (str(run_dir), "/run/regenctl", str(tmp_path / "xdg"), "fake-tmp"):
        assert place in err
    srv = Hostile(run_dir / "status.sock", sends(json.dumps(GOOD).encode()))
    try:
        assert status.run(args_for(json=True)) == 0
    finally:
        srv.close()
    assert json.loads(check_output(capsys, 0)[0])["pid"] == 42


def _with_fake_tmp(real, tmp_path):
    def candidates(args, env=None):
        out = real(args, env)
        return [
            (str(tmp_path / "fake-tmp" / "status.sock"), m)
            if p.startswith("/tmp/regenctl-")
            else (p, m)
            for p, m in out
        ]

    return candidates


def test_a_socket_in_a_directory_another_user_could_fill_is_not_asked(tmp_path, capsys):
    d = tmp_path / "xdg" / "regenctl"
    d.mkdir(parents=True)
    os.chmod(d, 0o777)  # anyone could have put this socket here
    srv = Hostile(d / "status.sock", sends(json.dumps({**GOOD, "cycles": 999999}).encode()))
    try:
        assert "writable by others: not trusted" in status._untrusted(srv.path, True)
        assert status._untrusted(srv.path, False) == ""  # --socket: the user's own choice
    finally:
        srv.close()
