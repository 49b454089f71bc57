"""sd_notify: systemd's readiness, watchdog and status protocol, written out in a few lines.

One datagram per message to ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract
namespace), always sent with ``MSG_DONTWAIT``: a listener that stops reading makes a send drop
(counted), never block the control cycle.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """sd_notify over a datagram socket; every send is non-blocking and never raises.

    ``address`` defaults to ``$NOTIFY_SOCKET``; without one, every send is a no-op (``enabled``
    False). ``watchdog_interval_s`` is how often to send ``WATCHDOG=1`` (a quarter of
    ``$WATCHDOG_USEC``), or None when systemd did not ask for it (or asked another PID).
    """

    def __init__(self, address: str | None = None, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        address = env.get("NOTIFY_SOCKET", "") if address is None else address
        self.address: str | bytes = ""
        self.sent = 0
        self.dropped = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        if address:
            self.address = "\0" + address[1:] if address.startswith("@") else address
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError as exc:
                self.last_error = str(exc)
                self._sock = None
        self.watchdog_interval_s: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 4e6

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify."""
        return self._sock is not None

    def send(self, *lines: str) -> bool:
        """Send one datagram of ``lines``; False when disabled, full or failed (counted)."""
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.sendto("\n".join(lines).encode(), socket.MSG_DONTWAIT, self.address)
        except OSError as exc:  # BlockingIOError when the listener does not read: drop it
            self.dropped += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
