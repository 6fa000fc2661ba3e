"""Start-up ready/go barrier over rotorlink/<run>/ctl/<service> Status messages (see Node.barrier).

Each service declares its data subscribers first, then calls the barrier. It publishes
Status(state='ready', message=<comma-separated services it has seen>) every `period` until it has seen every
expected service and all its publishers match. Because declarations travel on the same link ahead of the ready
put, having seen B's ready means B's subscribers are known here. After release a background responder re-publishes
'ready' whenever a peer's ready does not list us yet, so a late joiner (or one that missed our last put) is
released as well.
"""
from __future__ import annotations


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
    node.spawn(_responder(node, sub, run, me, seen))


async def _responder(node, sub, run: str, me: str, seen: set[str]):
    while True:
        item = await sub.recv()
        m = item.msg
        if m.service == me or m.state not in PRESENT or item.key != messages.key(run, graph.ctl(m.service)):
            continue
        seen.add(m.service)
        if m.state == "ready" and me not in m.message.split(","):
            announce_seen = ",".join(sorted(seen))
            node.status(run, me, "ready", announce_seen)
