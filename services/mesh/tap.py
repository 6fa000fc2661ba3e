"""Taps: in sim clock the logger's (and the live view's) copy of the data keys (graph.TAPPED).

A second subscriber on another core doubles the cost of every put on the lockstep's critical path
(docs/performance.md). So the owner of each tapped key sends the observers every message it put there, payload bytes
and attachment time, in put order, in Tap batches on tap/<service>; `untap` turns a batch back into the messages as
if received on their own keys, checking that the service owns each key and that each payload is a valid message.
"""
from __future__ import annotations

from services import graph, messages
from services.mesh.node import Pub, Received

TAP_EVERY = 50  # messages per Tap batch (one second of the 50 Hz loop)
TAP_BYTES = 24_000  # or fewer: a batch, base64 in JSON, stays well inside one zenoh batch (64 kB, never fragmented)


class TapSender:
    """Sim clock: the logger's copy of what this service put on its tapped keys (graph.TAPPED), in put order,
    sent in batches on tap/<service>."""

    def __init__(self, pub: Pub, service: str):
        self.pub, self.service = pub, service
        self.seq = 0
        self._keys: list[str] = []
        self._t: list[int] = []
        self._data: list[bytes] = []
        self._bytes = 0

    def add(self, suffix: str, t_ns: int, data: bytes) -> None:
        self._keys.append(suffix)
        self._t.append(t_ns)
        self._data.append(data)
        self._bytes += len(data)
        if len(self._t) >= TAP_EVERY or self._bytes >= TAP_BYTES:
            self.flush()

    def flush(self) -> None:
        if not self._t:
            return
        t_last = self._t[-1]
        self.pub.put(messages.Tap(stamp_ns=t_last, seq=self.seq, service=self.service, keys=self._keys,
                                  t_ns=self._t, data=self._data), t_last)
        self.seq += 1
        self._keys, self._t, self._data, self._bytes = [], [], [], 0


def untap(item, prefix: str, rejected) -> list:
    """The messages of one Tap (from tap/<service>) as if received on their own keys, in order. A tap from another
    service than its key's, for a key that is not tapped or that its service does not own, or a payload that is
    not a valid message of its key's kind, is refused and counted (the rest of the batch is kept)."""
    tap = item.msg
    if item.key != prefix + graph.tap(tap.service):
        rejected.add(item.key, "bad tap", f"from {tap.service!r}")
        return []
    owned = set(graph.published_by(tap.service)) & graph.TAPPED
    out = []
    for suffix, t_ns, data in zip(tap.keys, tap.t_ns, tap.data):
        if suffix not in owned:
            rejected.add(item.key, "bad tap", f"{tap.service!r} tapped {suffix!r}")
            continue
        try:
            out.append(Received(prefix + suffix, messages.decode(graph.TOPICS[suffix].kind, data), t_ns, data))
        except messages.MessageError as exc:
            rejected.add(item.key, "undecodable", str(exc))
    return out
