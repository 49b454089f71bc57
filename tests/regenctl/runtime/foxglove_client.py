"""A minimal client of the Foxglove SDK's WebSocket protocol for the tests (a real WebSocket
client, ``websockets``, speaking subprotocol ``foxglove.sdk.v1`` of foxglove-sdk 0.30): JSON
control messages (``advertise``, ``subscribe``), binary message data (opcode 1, subscription
id, log time, payload).

No fixed sleeps: :meth:`Client.connect` retries until the server's port answers, and
:meth:`Client.subscribe` returns once the server has applied the subscription (it subscribes to
the status topic as well and waits for its first message: a message published after the
subscription was applied, so the other topics of the same request are live too).
"""

from __future__ import annotations

import asyncio
import collections
import json
import struct
import time

import websockets

from regenctl.runtime.records.messages import TOPIC_STATUS

#: The subprotocol of foxglove-sdk's server (foxglove-sdk 0.30; the older foxglove-websocket
#: package spoke "foxglove.websocket.v1").
SUBPROTOCOL = "foxglove.sdk.v1"
_MESSAGE_DATA = 1


class Client:
    """One connection: the advertised channels, its subscriptions, the messages received."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}
        self._pending: collections.deque[tuple[str, int, dict]] = collections.deque()

    @classmethod
    async def connect(cls, port: int, timeout_s: float = 60.0, **kw) -> Client:
        """Connect (retrying while nothing listens yet) and wait for both channels' adverts."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], **kw
                )
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                await asyncio.sleep(0.05)  # a retry interval, not a readiness guess
        c = cls(ws)
        while len(c.channels) < 2:
            msg = json.loads(await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic())))
            if msg["op"] == "advertise":
                c.channels.update({ch["topic"]: ch for ch in msg["channels"]})
        return c

    async def subscribe(self, *topics: str, timeout_s: float = 60.0) -> None:
        """Subscribe to ``topics`` and the status topic; return once the server applied it."""
        wanted = [t for t in (*topics, TOPIC_STATUS) if t not in self.subs.values()]
        subs = []
        for i, topic in enumerate(dict.fromkeys(wanted), start=len(self.subs) + 1):
            self.subs[i] = topic
            subs.append({"id": i, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        end = time.monotonic() + timeout_s
        seen = len(self._pending)
        while not any(t == TOPIC_STATUS for t, _, _ in list(self._pending)[seen:]):
            self._pending.append(await self._receive(end))

    async def _receive(self, end: float) -> tuple[str, int, dict]:
        """The next message data: (topic, log time ns, decoded JSON)."""
        while True:
            data = await asyncio.wait_for(self.ws.recv(), max(0.1, end - time.monotonic()))
            if isinstance(data, bytes):
                op, sub, t_ns = struct.unpack_from("<BIQ", data)
                assert op == _MESSAGE_DATA, op
                return self.subs[sub], t_ns, json.loads(data[13:])

    async def messages(self, topic: str, n: int, timeout_s: float = 60.0) -> list[tuple[int, dict]]:
        """The next ``n`` messages on ``topic``: (log time ns, decoded JSON); others skipped."""
        out: list[tuple[int, dict]] = []
        end = time.monotonic() + timeout_s
        while len(out) < n:
            t, t_ns, msg = self._pending.popleft() if self._pending else await self._receive(end)
            if t == topic:
                out.append((t_ns, msg))
        return out
