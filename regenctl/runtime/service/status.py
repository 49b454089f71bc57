"""The daemon's status socket: a Unix stream socket answering each connection with one JSON
document (the server, :class:`StatusServer`), and where it is (:func:`default_status_path`).

Standard library only: ``regenctl status`` imports this and nothing heavier.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import selectors
import socket
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: Longest a status client may take to accept its answer before it is dropped, s.
STATUS_SEND_TIMEOUT_S = 1.0
#: Most status answers rendered per second (a connection flood gets a cached answer).
STATUS_RENDER_INTERVAL_S = 0.1


def default_status_path(configured: str = "", env: dict[str, str] | None = None) -> Path:
    """The status socket: ``configured``, else status.sock under the runtime directory."""
    if configured:
        return Path(configured)
    env = dict(os.environ) if env is None else env
    if env.get("RUNTIME_DIRECTORY"):
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0]) / "status.sock"
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "regenctl" / "status.sock"
    return Path(f"/tmp/regenctl-{os.getuid()}") / "status.sock"


def _json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float as None (JSON has no NaN), tuples as lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


class StatusServer:
    """A Unix stream socket (mode 0660) that answers each connection with one JSON document.

    The client need not send anything; whatever it sends is read and thrown away. The answer is
    rendered at most every :data:`STATUS_RENDER_INTERVAL_S` (a flood of connections gets the
    cached one) and sent without blocking; then the server shuts its side and reads (discarding)
    until the client closes. A client that takes nothing, or does not close, for
    :data:`STATUS_SEND_TIMEOUT_S` is dropped; beyond ``max_clients`` open connections a new one
    is closed at once. All of it runs in this server's own thread at normal priority.
    """

    def __init__(self, path: Path, render: Callable[[], dict[str, Any]], max_clients: int = 8):
        self.path = Path(path)
        self.render = render
        self.max_clients = max_clients
        self.served = 0
        self.refused = 0
        self._sel = selectors.DefaultSelector()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False
        self._cache: bytes = b""
        self._cache_t = -math.inf
        self._clients: dict[socket.socket, list[Any]] = {}

    def start(self) -> None:
        """Bind (replacing a stale socket file), chmod 0660 and start serving."""
        self.path.parent.mkdir(parents=True, exist_ok=True, mode=0o750)
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                os.unlink(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        sock.listen(16)
        sock.setblocking(False)
        self._sock = sock
        self._sel.register(sock, selectors.EVENT_READ, "accept")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._serve, name="regenctl-status", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and remove the socket file."""
        self._stop = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(2.0)
        for c in list(self._clients):
            self._drop(c)
        if self._sock is not None:
            self._sock.close()
            with contextlib.suppress(OSError):
                os.unlink(self.path)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _answer(self) -> bytes:
        now = time.monotonic()
        if now - self._cache_t >= STATUS_RENDER_INTERVAL_S:
            try:
                text = json.dumps(_json_safe(self.render()), allow_nan=False, default=str)
            except Exception as exc:  # a bug in rendering must not kill the server
                text = json.dumps({"error": f"{type(exc).__name__}: {exc}"})
            self._cache = (text + "\n").encode()
            self._cache_t = now
        return self._cache

    def _drop(self, c: socket.socket) -> None:
        self._clients.pop(c, None)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(c)
        c.close()

    def _serve(self) -> None:
        while not self._stop:
            timeout = STATUS_SEND_TIMEOUT_S if self._clients else None
            for key, events in self._sel.select(timeout):
                if key.data == "wake":
                    return
                if key.data == "accept":
                    self._accept()
                    continue
                c = key.fileobj
                assert isinstance(c, socket.socket)
                try:
                    self._handle(c, events)
                except Exception:  # whatever went wrong with one client, serve the others
                    self._drop(c)
            now = time.monotonic()
            for c, (_buf, since, _eof) in list(self._clients.items()):
                if now - since > STATUS_SEND_TIMEOUT_S:
                    self._drop(c)

    def _handle(self, c: socket.socket, events: int) -> None:
        if events & selectors.EVENT_READ:
            try:
                eof = not c.recv(4096)  # whatever a client sends is thrown away
            except OSError:
                eof = True
            if eof:  # the client closed: done with it
                self._drop(c)
                return
        if events & selectors.EVENT_WRITE and c in self._clients:
            self._send(c)

    def _accept(self) -> None:
        assert self._sock is not None
        try:
            c, _ = self._sock.accept()
        except OSError:
            return
        if len(self._clients) >= self.max_clients:
            self.refused += 1
            c.close()
            return
        c.setblocking(False)
        self._clients[c] = [self._answer(), time.monotonic(), False]
        self._sel.register(c, selectors.EVENT_READ | selectors.EVENT_WRITE)

    def _send(self, c: socket.socket) -> None:
        st = self._clients[c]
        try:
            n = c.send(st[0])
        except BlockingIOError:
            return
        except OSError:
            self._drop(c)
            return
        st[0] = st[0][n:]
        st[1] = time.monotonic()  # progress: the send timeout counts from here
        if not st[0]:
            # answered: end our side and wait (reading) for the client to close. Closing now
            # with its garbage unread would reset the connection and lose the answer.
            self.served += 1
            st[2] = True
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_WR)
            self._sel.modify(c, selectors.EVENT_READ)


#: Largest status answer a client accepts, bytes (a document is a few kB).
MAX_ANSWER_BYTES = 1 << 20
#: Deepest nesting a client accepts in a status document.
MAX_DEPTH = 8


class StatusError(Exception):
    """What a status socket answered is not a status document (or nothing came in time)."""


def _finite(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"number out of range: {text[:40]}")
    return v


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _depth(obj: Any, limit: int) -> bool:
    """True when ``obj`` nests at most ``limit`` containers deep (iteratively: no recursion)."""
    stack = [(obj, 0)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (dict, list)):
            if d >= limit:
                return False
            stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return True


def parse_status(data: bytes) -> dict[str, Any]:
    """The JSON object in a status answer; :class:`StatusError` saying what is wrong otherwise
    (empty, not UTF-8, not JSON, NaN or infinite numbers, too deep, not an object)."""
    if not data.strip():
        raise StatusError("empty answer: the socket closed without a status document")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StatusError(f"the answer is not UTF-8 text (byte {exc.start})") from None
    try:
        doc = json.loads(text, parse_float=_finite, parse_constant=_no_constant)
    except RecursionError:
        raise StatusError("the answer nests too deeply to be a status document") from None
    except ValueError as exc:  # JSONDecodeError, an integer of too many digits, NaN ...
        raise StatusError(f"the answer is not a JSON document: {str(exc)[:120]}") from None
    if not isinstance(doc, dict):
        kind = {list: "a list", str: "a string", bool: "true/false", type(None): "null"}.get(
            type(doc), "a number"
        )
        raise StatusError(f"the answer is {kind}, not a status document (a JSON object)")
    if not _depth(doc, MAX_DEPTH):
        raise StatusError(f"the answer nests deeper than {MAX_DEPTH} levels")
    return doc


def read_status(
    path: str | os.PathLike[str],
    timeout_s: float = 2.0,
    max_bytes: int = MAX_ANSWER_BYTES,
) -> dict[str, Any]:
    """Connect to a daemon's status socket and return its JSON object.

    ``timeout_s`` bounds the whole exchange (a server trickling a byte at a time is cut off),
    ``max_bytes`` the answer. OSError when nothing listens (or the backlog stays full past the
    deadline: the error says so), :class:`StatusError` when the answer is not a status document.
    """
    deadline = time.monotonic() + timeout_s
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    try:
        s.setblocking(False)
        while True:
            try:
                s.connect(os.fspath(path))
                break
            except (BlockingIOError, InterruptedError):  # EAGAIN: the listen backlog is full
                if time.monotonic() >= deadline:
                    raise OSError(
                        11, f"the daemon's connection backlog stayed full for {timeout_s:g} s"
                    ) from None
                time.sleep(0.01)
        buf = bytearray()
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise StatusError(
                    f"no complete answer within {timeout_s:g} s ({len(buf)} bytes came)"
                )
            r, _, _ = select.select([s], [], [], left)
            if not r:
                continue
            try:
                b = s.recv(65536)
            except (BlockingIOError, InterruptedError):
                continue
            if not b:
                break
            buf += b
            if len(buf) > max_bytes:
                raise StatusError(f"the answer is larger than {max_bytes} bytes")
    finally:
        s.close()
    return parse_status(bytes(buf))
