"""The Foxglove WebSocket side: one server, JSON channels with JSON schemas, who is subscribed.

foxglove-sdk's `log()` never blocks: each client has a bounded queue (`backlog` messages) and the oldest data
message is dropped when a slow client lets it fill. Messages are logged only while some client is subscribed to
the channel, so with no client the server costs nothing per message.
"""
from __future__ import annotations

import threading

import foxglove

from services.usage import UsageError
from services.viewer.schemas import schema_bytes

BACKLOG = 1024  # messages per client (foxglove-sdk's default)


class AddressError(UsageError, ValueError):
    """A bad --live value; the message names the option."""


def parse_address(value: str, option: str = "--live") -> tuple[str, int]:
    """`[HOST:]PORT` -> (host, port); host defaults to loopback (the view is local unless asked otherwise)."""
    host, sep, port = str(value).rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    try:
        n = int(port)
    except ValueError:
        raise AddressError(f"{option} {value!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= n <= 65535 or not host:
        raise AddressError(f"{option} {value!r}: port must be 0..65535 and the host non-empty")
    return host, n


class _Listener(foxglove.ServerListener):
    """Subscription counts per channel id (called from the server's threads)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.subs: dict[int, int] = {}
        self.clients: set[int] = set()
        self.max_clients = 0
        self.subscriptions = 0

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self.subs[channel.id] = self.subs.get(channel.id, 0) + 1
            self.clients.add(client.id)
            self.max_clients = max(self.max_clients, len(self.clients))
            self.subscriptions += 1

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            n = self.subs.get(channel.id, 0) - 1
            if n > 0:
                self.subs[channel.id] = n
            else:
                self.subs.pop(channel.id, None)


class LiveServer:
    """`LiveServer(host, port, {topic: (schema name, schema dict | bytes)})`; `log(topic, data, log_ns)`."""

    def __init__(self, host: str, port: int, channels: dict[str, tuple[str, object]], *, name: str = "rotorlink",
                 backlog: int = BACKLOG):
        self.listener = _Listener()
        self.backlog = backlog
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, server_listener=self.listener,
                                                 message_backlog_size=backlog)
        except Exception as exc:  # address in use, bad host
            raise AddressError(f"--live {host}:{port}: cannot serve there: {exc}") from None
        self.port = self._server.port
        self.host = host
        self._channels: dict[str, foxglove.Channel] = {}
        self._ids: dict[str, int] = {}
        for topic, (schema_name, schema) in channels.items():
            data = schema if isinstance(schema, bytes) else schema_bytes(schema)
            ch = foxglove.Channel(topic, message_encoding="json",
                                  schema=foxglove.Schema(name=schema_name, encoding="jsonschema", data=data))
            self._channels[topic] = ch
            self._ids[topic] = ch.id()
        self.served: dict[str, int] = {}  # topic -> messages handed to the server with a subscriber present

    @property
    def subscribed(self) -> bool:
        return bool(self.listener.subs)

    def is_subscribed(self, topic: str) -> bool:
        return self._ids.get(topic) in self.listener.subs

    def log(self, topic: str, data: bytes, log_ns: int) -> None:
        if self._ids[topic] not in self.listener.subs:
            return
        self._channels[topic].log(data, log_time=max(log_ns, 0))
        self.served[topic] = self.served.get(topic, 0) + 1

    def report(self) -> dict:
        li = self.listener
        return {"served": dict(sorted(self.served.items())), "clients": li.max_clients,
                "subscriptions": li.subscriptions, "backlog": self.backlog}

    def close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            for ch in self._channels.values():
                ch.close()
            server.stop()
