"""Start-up ready/go barrier over rotorlink/<run>/ctl/<service> Status messages (see Node.barrier).

Each service declares its data subscribers first, then calls the barrier. It publishes
Status(state='ready', message=<comma-separated services it has seen>) every `period` until it has seen every
expected service and all its publishers match. Because declarations travel on the same link ahead of the ready
put, having seen B's ready means B's subscribers are known here. After release a responder re-publishes 'ready'
whenever a peer's ready does not list us yet, so a late joiner (or one that missed our last put) is released as
well; it answers from zenoh's callback thread, so it works while a lockstep service blocks its event loop.
"""
from __future__ import annotations

import threading

from services import graph
from services import messages
from services.clock import wall_seconds

PRESENT = {"ready", "running"}


async def run_barrier(node, run: str, me: str, expected: set[str], timeout: float, pubs: list, period: float):
    if not me or "," in me or "/" in me:
        raise ValueError(f"bad service name {me!r} (no ',' or '/')")
    expected = set(expected) - {me}
    sub = node.subscribe(messages.key(run, graph.ctl("*")))
    seen: set[str] = set()

    def announce():
        node.status(run, me, "ready", ",".join(sorted(seen)))

    loop_t = wall_seconds
    deadline = loop_t() + timeout
    announce()
    next_announce = loop_t() + period
    try:
        while True:
            for item in sub.drain():
                m = item.msg
                if m.service != me and m.state in PRESENT and item.key == messages.key(run, graph.ctl(m.service)):
                    seen.add(m.service)
            unmatched = [p.key for p in pubs if not p.matching]
            if expected <= seen and not unmatched:
                break
            now = loop_t()
            if now >= deadline:
                missing = sorted(expected - seen)
                raise TimeoutError(
                    f"{me}: barrier of run {run!r} timed out after {timeout:g} s; "
                    f"no ready from {missing or 'nobody'}; publishers without subscriber: {unmatched or 'none'}")
            if now >= next_announce:
                announce()
                next_announce = now + period
            item = await sub.recv_timeout(max(0.0, min(next_announce, deadline) - now))
            if item is not None:
                sub._q.appendleft(item)  # handled by the drain at the top of the loop
    except BaseException:
        sub._z.undeclare()
        raise
    announce()
    _Responder(node, sub, run, me, seen, period).start()


class _Responder:
    """After release: re-publish 'ready' whenever a peer's ready does not list `me` yet, from zenoh's own callback
    thread. A released lockstep service blocks its event loop in zenoh (BlockingSubscription), so an asyncio task
    would never run and a peer that missed our last put (it started late, or a forged status released us before
    it came) would wait at its barrier until it timed out. Answers never wait on a congested link (DROP) and are at
    most one per `period / 2` whatever a flood of statuses asks (the late peer repeats its ready every `period`)."""

    def __init__(self, node, sub, run: str, me: str, seen: set[str], period: float):
        self.node, self.sub, self.run, self.me, self.seen = node, sub, run, me, seen
        self.min_interval = period / 2
        self._last = float("-inf")
        self._lock = threading.Lock()
        self.answers = 0

    def start(self) -> None:
        node = self.node
        node.ctl_publisher(self.run, self.me, drop=True)  # declared here, not inside zenoh's callback
        node.on_sample(self.sub.key_expr, self.handle)
        old, self.sub = self.sub, None
        old.undeclare()
        for item in old.drain():  # what came before the callback subscriber existed
            self.handle(item)

    def handle(self, item) -> None:
        m, me = item.msg, self.me
        if m.service == me or m.state not in PRESENT or item.key != messages.key(self.run, graph.ctl(m.service)):
            return
        self.seen.add(m.service)
        if m.state != "ready" or me in m.message.split(","):
            return
        with self._lock:
            now = wall_seconds()
            if now - self._last < self.min_interval:
                return
            self._last = now
            self.answers += 1
        self.node.status(self.run, me, "ready", ",".join(sorted(self.seen)), drop=True)
