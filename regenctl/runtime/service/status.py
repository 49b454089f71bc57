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


class StatusSocketBusy(OSError):
    """Another daemon serves (or holds) this status socket."""

    def __init__(self, text: str) -> None:
        super().__init__(16, text)  # EBUSY

    def __str__(self) -> str:
        return str(self.args[1])


def _answers(address: str) -> bool:
    """True when something accepts a connection on ``address`` (a live daemon)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC) as s:
        s.settimeout(0.5)
        try:
            s.connect(address)
        except BlockingIOError:
            return True  # listening, backlog full: alive
        except OSError:
            return False
        return True


class StatusServer:
    """A Unix stream socket (mode 0660) that answers each connection with one JSON document.

    The client need not send anything; whatever it sends is read and thrown away. The answer is
    rendered at most every :data:`STATUS_RENDER_INTERVAL_S` (a flood of connections gets the
    cached one) and sent without blocking; then the server shuts its side and reads (discarding)
    until the client closes. A client that half-closes (``shutdown(SHUT_WR)``) still gets its
    answer. A client that takes nothing, or does not close, for :data:`STATUS_SEND_TIMEOUT_S` is
    dropped; beyond ``max_clients`` open connections a new one gets one line
    (``{"error": "busy: ..."}``) and is closed; the backlog is the system's largest and every
    pending connection is accepted at each wake-up, so a client is told rather than left
    hanging. All of it runs in this server's own thread at normal priority.

    The socket's directory is taken with :func:`hal.files.open_directory` (created 0700 when
    missing; refused with a line naming it when it, or one above it, is a link another user
    made, is owned by another user or is writable by others), and a directory others may add
    names to (``/tmp`` itself) is refused too. Within it: a lock file (``<name>.lock``, held
    for the server's life) makes one server per socket; a socket file already there is probed
    first (a daemon that answers keeps it, :class:`StatusSocketBusy`) and removed only when
    stale; the new socket is bound through the directory's descriptor
    (``/proc/self/fd/<fd>/<name>``), and :meth:`stop` removes it only while it is still the
    inode this server created.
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
        self._dir: Any = None  # hal.files.Directory of the socket
        self._lock_fd = -1
        self._inode: tuple[int, int] | None = None

    def _claim(self) -> tuple[Any, str]:
        """The checked directory and the socket's name in it, with the lock held."""
        import fcntl

        from hal import files

        parent, name = os.path.split(os.path.abspath(self.path))
        d = files.open_directory(parent, create=True, mode=0o700)
        try:
            if d.shared:
                raise files.UnsafePath(
                    "others may add names to this directory (sticky, writable by others): a "
                    "status socket needs a directory of its own",
                    parent,
                )
            lock = name + ".lock"
            opened = d.open(lock, os.O_RDWR)
            if opened is None:
                try:
                    fd = d.create(lock, os.O_RDWR, 0o600)
                except FileExistsError:
                    opened = d.open(lock, os.O_RDWR)
                    if opened is None:
                        raise
                    fd = opened[0]
            else:
                fd = opened[0]
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = files.lock_holder(fd)
                os.close(fd)
                who = f" (pid {holder})" if holder else ""
                raise StatusSocketBusy(
                    f"{self.path}: another regenctl{who} serves this status socket (holds {lock})"
                ) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            self._lock_fd = fd
            st = d.entry(name)
            if st is not None:
                if not stat.S_ISSOCK(st.st_mode):
                    raise files.UnsafePath("is not a socket: left alone", d.name(name))
                if _answers(self._address(d, name)):
                    raise StatusSocketBusy(
                        f"{self.path}: a daemon answers on this status socket: left to it"
                    )
                d.unlink(name, inode=(st.st_dev, st.st_ino))  # stale: its daemon is gone
        except BaseException:
            self._release_lock()
            d.close()
            raise
        return d, name

    @staticmethod
    def _address(d: Any, name: str) -> str:
        """Where to bind or connect: through the directory's descriptor when /proc has it."""
        via = f"/proc/self/fd/{d.fd}"
        return f"{via}/{name}" if os.path.isdir(via) else d.name(name)

    def _release_lock(self) -> None:
        if self._lock_fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = -1

    def start(self) -> None:
        """Claim the socket (see the class docstring), bind it 0660 and start serving.

        Raises :class:`hal.files.UnsafePath` / :class:`StatusSocketBusy` (both OSError, each
        naming the path) when the socket cannot be taken safely."""
        d, name = self._claim()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)  # 0660: the group may connect
        try:
            sock.bind(self._address(d, name))
            st = d.entry(name)
        except BaseException:
            sock.close()
            self._release_lock()
            d.close()
            raise
        finally:
            os.umask(old)
        self._dir, self._name = d, name
        self._inode = (st.st_dev, st.st_ino) if st is not None else None
        sock.listen(socket.SOMAXCONN)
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
            self._sock = None
        if self._dir is not None:
            if self._inode is not None:  # only the socket this server made, never a newcomer
                with contextlib.suppress(OSError):
                    self._dir.unlink(self._name, inode=self._inode)
            self._dir.close()
            self._dir = None
        self._release_lock()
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
        st = self._clients[c]
        if events & selectors.EVENT_READ:
            try:
                eof = not c.recv(4096)  # whatever a client sends is thrown away
            except OSError:
                eof = True
            if eof and (st[2] or not st[0]):  # closed after its answer: done with it
                self._drop(c)
                return
            if eof:  # half-closed before its answer: still answered, then closed
                self._sel.modify(c, selectors.EVENT_WRITE)
        if events & selectors.EVENT_WRITE and c in self._clients:
            self._send(c)

    def _accept(self) -> None:
        assert self._sock is not None
        for _ in range(4096):  # everything pending now: none is left in the backlog
            try:
                c, _ = self._sock.accept()
            except OSError:
                return
            if len(self._clients) >= self.max_clients:
                self.refused += 1
                with contextlib.suppress(OSError):
                    c.send(
                        b'{"error": "busy: the daemon serves %d status clients at once; '
                        b'try again"}\n' % self.max_clients,
                        socket.MSG_DONTWAIT,
                    )
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
                continue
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
