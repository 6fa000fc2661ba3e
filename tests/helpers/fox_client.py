"""A headless Foxglove WebSocket client (subprotocol foxglove.sdk.v1) for tests and benchmarks.

`collect(url, ...)` connects (retrying until `connect_timeout`), subscribes to every advertised channel and gathers
binary message frames (0x01 | u32 subscription id | u64 log time ns | payload) until the server closes the
connection or `seconds` pass. `read=False` subscribes and then never reads: a stalled client.
"""
from __future__ import annotations

import asyncio
import json
import struct
import time
from dataclasses import dataclass, field

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
_HEAD = struct.Struct("<BIQ")


@dataclass
class Collected:
    channels: dict[int, dict] = field(default_factory=dict)  # channel id -> advertised channel
    messages: list[tuple[str, int, bytes, float]] = field(default_factory=list)  # topic, log ns, payload, recv s
    server_info: dict | None = None

    def by_topic(self) -> dict[str, list[tuple[int, bytes, float]]]:
        out: dict[str, list] = {}
        for topic, log_ns, data, t in self.messages:
            out.setdefault(topic, []).append((log_ns, data, t))
        return out


async def _connect(url: str, timeout: float):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=2)
        except (OSError, websockets.exceptions.WebSocketException, asyncio.TimeoutError):
            if time.monotonic() >= deadline:
                raise
            await asyncio.sleep(0.1)


async def collect(url: str, seconds: float = 60.0, *, connect_timeout: float = 30.0, read: bool = True,
                  on_connect=None) -> Collected:
    out = Collected()
    ws = await _connect(url, connect_timeout)
    if on_connect is not None:
        on_connect()
    sub_topic: dict[int, str] = {}
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            except websockets.exceptions.ConnectionClosed:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    out.server_info = msg
                elif msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        out.channels[ch["id"]] = ch
                        sid = len(sub_topic) + 1
                        sub_topic[sid] = ch["topic"]
                        subs.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if not read:
                        await asyncio.sleep(max(0.0, end - time.monotonic()))
                        break
            elif frame[0] == 1:
                _op, sid, log_ns = _HEAD.unpack_from(frame)
                out.messages.append((sub_topic[sid], log_ns, bytes(frame[_HEAD.size:]), time.monotonic()))
    finally:
        await ws.close()
    return out


def collect_sync(url: str, seconds: float = 60.0, **kw) -> Collected:
    return asyncio.run(collect(url, seconds, **kw))
