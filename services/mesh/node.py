"""One zenoh session per service, usable from asyncio.

- `Node` is an async context manager that always closes its session (also on exceptions and cancellation, and
  from an atexit hook as a last resort): an unclosed session with a callback subscriber hangs the process at exit.
- `Pub.put(msg, t_appear_ns)` sends `messages.encode(msg)` with the 8-byte little-endian signed ns attachment.
- `Subscription` bridges zenoh's callback thread to asyncio cheaply: the callback decodes the sample, appends the
  item to a deque and wakes the loop (`call_soon_threadsafe`) only when the consumer is parked waiting. Under load
  the consumer drains the deque without any cross-thread wake-up.
- Bad payloads (garbage, truncated, wrong schema, unknown key, bad attachment) are counted per key in
  `node.bad_counts`, logged (first time per key, then at most every `BAD_LOG_PERIOD_S`) and dropped.
- `barrier()` is the start-up handshake that beats the discovery race.
- Congestion: BLOCK by default (lockstep: order, no deadline). A wall-clock flight's puts use DROP on the queued
  transport (zconfig, lowlatency off), so a hung reader loses messages on its own link only (docs/reliability.md).
"""
from __future__ import annotations

import asyncio
import atexit
import collections
import logging
import struct
import threading
import weakref
from typing import Any, Callable, Iterable, NamedTuple

import zenoh

from services import graph
from services import messages
from services.clock import wall_seconds
from services.rejects import Rejections

log = logging.getLogger("rotorlink.mesh")

_T = struct.Struct("<q")
BAD_LOG_PERIOD_S = 10.0
KIND_CACHE = 1024  # keys whose kind is remembered (a run has a few dozen; a flood of new keys is not cached)
_UNSEEN = object()
_open_sessions: "weakref.WeakSet[Node]" = weakref.WeakSet()
DROP, BLOCK = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK


@atexit.register
def _close_leftovers() -> None:  # last resort against the hang at exit
    for node in list(_open_sessions):
        node.close()


class Received(NamedTuple):
    key: str
    msg: Any  # decoded message (None when the subscription was made with decode=False)
    t_ns: int  # time the message appeared on the mesh (attachment)
    raw: bytes


class Pub:
    """A declared publisher on one key."""

    def __init__(self, zpub: zenoh.Publisher, key: str):
        self._z = zpub
        self.key = key

    def put(self, msg, t_appear_ns: int) -> int:
        """Publish a message; returns its encoded size."""
        data = messages.encode(msg)
        self._z.put(data, attachment=_T.pack(t_appear_ns))
        return len(data)

    def put_raw(self, data: bytes, t_ns: int | None) -> None:
        """Send bytes as they are (link deliveries, replay, tests); `t_ns=None` sends no attachment."""
        self._z.put(data, attachment=None if t_ns is None else _T.pack(t_ns))

    @property
    def matching(self) -> bool:
        """True when at least one subscriber somewhere matches this key."""
        return self._z.matching_status.matching


class Subscription:
    """Async receiver of one subscriber: `await sub.recv()`, `async for item in sub`, `sub.drain()`."""

    def __init__(self, node: "Node", key_expr: str, decode: bool):
        self._node = node
        self.key_expr = key_expr
        self._decode = decode
        self._q: collections.deque[Received] = collections.deque()
        self._waiter: asyncio.Future | None = None
        self._loop = node._loop
        self._thread = threading.get_ident()  # the loop's (a subscription is made in it)
        self.received = 0
        self.wakeups = 0  # cross-thread wake-ups actually issued (for benchmarks)
        self._z = None

    # --- zenoh thread -------------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = self._node._convert(sample, self._decode)
        if item is None:
            return
        self._q.append(item)
        self.received += 1
        waiter = self._waiter
        if waiter is not None:
            self._waiter = None
            if threading.get_ident() == self._thread:  # a put of this process's own loop (composed services)
                _wake(waiter)
                return
            self.wakeups += 1
            self._loop.call_soon_threadsafe(_wake, waiter)

    # --- asyncio side -------------------------------------------------------------------------------------
    async def recv(self) -> Received:
        q = self._q
        while True:
            if q:
                return q.popleft()
            fut = self._loop.create_future()
            self._waiter = fut  # publish the waiter first, then re-check: no lost wake-up
            if q:
                self._waiter = None
                return q.popleft()
            try:
                await fut
            finally:
                self._waiter = None

    async def recv_timeout(self, timeout: float) -> Received | None:
        """Next item, or None after `timeout` seconds."""
        if self._q:
            return self._q.popleft()
        # Not asyncio.wait_for: on Python 3.11 it returns the item and drops a cancel (SIGTERM) that comes in the
        # same loop turn as the item, so a stopped logger waited on at its barrier.
        try:
            async with asyncio.timeout(timeout):
                return await self.recv()
        except TimeoutError:
            return None

    def drain(self) -> list[Received]:
        """Everything already received, without waiting."""
        out = []
        q = self._q
        while q:
            out.append(q.popleft())
        return out

    def undeclare(self) -> None:
        self._z.undeclare()

    def __len__(self) -> int:
        return len(self._q)

    def __aiter__(self):
        return self

    async def __anext__(self) -> Received:
        return await self.recv()


class BlockingSubscription:
    """A lockstep input read from zenoh's FIFO in the caller's thread, no bridge. In virtual-time lockstep the
    awaited message is the only thing a service can act on, so blocking the loop while waiting costs nothing and
    saves the thread hand-off of the asyncio bridge (docs/performance.md). `recv` has no timeout: a stalled peer
    is caught by the launcher, or by the shell's watchdog when a service runs on its own."""

    def __init__(self, node: "Node", key_expr: str, decode: bool):
        self._node = node
        self.key_expr = key_expr
        self._decode = decode
        self.received = 0
        self._z = node.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(1 << 16))

    async def recv(self) -> Received:
        while True:
            item = self._node._convert(self._z.recv(), self._decode)
            if item is not None:
                self.received += 1
                return item

    async def recv_timeout(self, timeout: float) -> Received | None:
        return await self.recv()

    def drain(self) -> list[Received]:
        out = []
        while (sample := self._z.try_recv()) is not None:
            item = self._node._convert(sample, self._decode)
            if item is not None:
                out.append(item)
        self.received += len(out)
        return out


class RingSubscription:
    """The newest `capacity` samples of a key expression in zenoh's ring buffer: a reader that falls behind loses
    the oldest, and never pushes back on a publisher (the live view). Read with `drain()`."""

    def __init__(self, node: "Node", key_expr: str, capacity: int):
        self._node = node
        self.key_expr = key_expr
        self._z = node.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))

    def drain(self) -> list[Received]:
        """What the ring holds, oldest first, decoded (bad payloads are counted by the node and left out)."""
        out = []
        convert, z = self._node._convert, self._z
        while (sample := z.try_recv()) is not None:
            item = convert(sample, True)
            if item is not None:
                out.append(item)
        return out

    def undeclare(self) -> None:
        self._z.undeclare()


class MergedSubscription:
    """Several key expressions as one queue in arrival order: per link, the order the messages were put (the
    logger's view of a run depends on it; one FIFO per key would lose it). Zenoh's own thread queues each sample
    (indirect=False: no Python thread in between, which would reorder keys); `drain` converts them."""

    def __init__(self, node: "Node", key_exprs: list[str], decode: bool):
        self._node = node
        self.key_expr = ",".join(key_exprs)
        self._decode = decode
        self._q: collections.deque = collections.deque()
        self.received = 0
        self._z = [node.session.declare_subscriber(k, zenoh.handlers.Callback(self._q.append, indirect=False))
                   for k in key_exprs]

    def drain(self) -> list[Received]:
        out = []
        q, convert = self._q, self._node._convert
        while q:
            item = convert(q.popleft(), self._decode)
            if item is not None:
                out.append(item)
        self.received += len(out)
        return out

    def __len__(self) -> int:
        return len(self._q)


def _wake(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


class Node:
    """Owns one zenoh session. Use `async with Node(cfg, name=...) as node:`."""

    def __init__(self, config: zenoh.Config, *, name: str = "node"):
        self.name = name
        self._config = config
        self._session: zenoh.Session | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self.bad_counts: dict[str, int] = {}
        self.rejected = Rejections(name)  # the same drops per key and reason (undecodable, bad attachment, ...)
        self.callback_errors = 0
        self._bad_logged: dict[str, float] = {}
        self._tasks: set[asyncio.Task] = set()
        self._ctl_pubs: dict[tuple[str, bool], Pub] = {}
        self._kinds: dict[str, str | None] = {}  # full key -> message kind, the keys seen so far
        self._ctl_seq: dict[str, int] = {}
        self._ctl_lock = threading.Lock()
        self._keep: list = []  # callback subscribers that live as long as the session (the barrier's responder)

    # --- lifecycle ----------------------------------------------------------------------------------------
    async def __aenter__(self) -> "Node":
        self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        for task in list(self._tasks):
            task.cancel()
        self.close()

    def open(self) -> "Node":
        self._loop = asyncio.get_running_loop()
        self._session = zenoh.open(self._config)
        _open_sessions.add(self)
        return self

    def close(self) -> None:
        """Idempotent; safe from finally blocks and signal-driven shutdown."""
        session, self._session = self._session, None
        if session is not None:
            _open_sessions.discard(self)
            try:
                session.close()
            except Exception as exc:  # closing must never mask the original error
                log.warning("%s: error closing zenoh session: %s", self.name, exc)

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"node {self.name!r} is not open")
        return self._session

    # --- pub/sub ------------------------------------------------------------------------------------------
    def publisher(self, key: str, *, express: bool = True,
                  congestion_control: zenoh.CongestionControl = BLOCK) -> Pub:
        z = self.session.declare_publisher(key, congestion_control=congestion_control, express=express)
        return Pub(z, key)

    def subscribe(self, key_expr: str, *, decode: bool = True, blocking: bool = False, direct: bool = False):
        """An asyncio Subscription, or with `blocking` a BlockingSubscription (lockstep inputs). `direct`: zenoh
        calls the subscription in the thread that has the sample, with no thread of its own in between; a put of
        this session is then delivered inside the put itself, which wakes a reader on the same loop without a
        thread switch (composed services, docs/mesh.md)."""
        if blocking:
            return BlockingSubscription(self, key_expr, decode)
        sub = Subscription(self, key_expr, decode)
        handler = zenoh.handlers.Callback(sub._on_sample, indirect=False) if direct else sub._on_sample
        sub._z = self.session.declare_subscriber(key_expr, handler)
        return sub

    def on_sample(self, key_expr: str, handler: Callable[[Received], None]) -> None:
        """handler(item) on zenoh's thread for each decoded sample of key_expr, for the session's life: bad
        payloads counted and dropped as for a subscription, an error in the handler counted, never raised."""
        def on(sample: zenoh.Sample) -> None:
            try:
                item = self._convert(sample, True)
                if item is not None:
                    handler(item)
            except Exception as exc:
                self._callback_error(exc)

        self._keep.append(self.session.declare_subscriber(key_expr, on))

    def ring(self, key_expr: str, capacity: int) -> RingSubscription:
        """A subscriber that keeps only the newest `capacity` samples (see RingSubscription)."""
        return RingSubscription(self, key_expr, capacity)

    def subscribe_many(self, key_exprs: Iterable[str], *, decode: bool = True) -> "MergedSubscription":
        """Several key expressions read as one FIFO, in arrival order (see MergedSubscription)."""
        return MergedSubscription(self, list(key_exprs), decode)

    async def wait_matching(self, pubs: Pub | Iterable[Pub], timeout: float) -> None:
        """Wait until every publisher has a matching subscriber; TimeoutError names the unmatched keys."""
        pubs = [pubs] if isinstance(pubs, Pub) else list(pubs)
        deadline = wall_seconds() + timeout
        delay = 0.001
        while True:
            missing = [p.key for p in pubs if not p.matching]
            if not missing:
                return
            if wall_seconds() >= deadline:
                raise TimeoutError(f"{self.name}: no subscriber matched {missing} within {timeout:g} s")
            await asyncio.sleep(delay)
            delay = min(delay * 2, 0.02)

    # --- control plane ------------------------------------------------------------------------------------
    def status(self, run: str, me: str, state: str, message: str = "", t: float = 0.0, stamp_ns: int = 0,
               drop: bool = False) -> None:
        """Publish a Status on rotorlink/<run>/ctl/<me> (one seq counter per node and key); `drop`: never wait on a
        congested link (progress during a wall-clock flight)."""
        key = messages.key(run, graph.ctl(me))
        pub = self.ctl_publisher(run, me, drop)
        with self._ctl_lock:  # also called from zenoh's thread (the barrier's responder)
            seq = self._ctl_seq.get(key, 0)
            self._ctl_seq[key] = seq + 1
        pub.put(messages.Status(stamp_ns=stamp_ns, seq=seq, service=me, state=state, message=message, t=t),
                stamp_ns)

    def ctl_publisher(self, run: str, me: str, drop: bool = False) -> Pub:
        """The publisher of rotorlink/<run>/ctl/<me> (declared once per congestion control)."""
        key = messages.key(run, graph.ctl(me))
        with self._ctl_lock:
            pub = self._ctl_pubs.get((key, drop))
            if pub is None:
                pub = self._ctl_pubs[(key, drop)] = self.publisher(key, congestion_control=DROP if drop else BLOCK)
            return pub

    async def barrier(self, run: str, me: str, expected: Iterable[str], timeout: float, *,
                      publishers: Iterable[Pub] = (), period: float = 0.05) -> None:
        """Ready/go handshake: returns once `me` has seen 'ready' from every expected service and every one of
        `publishers` matches a subscriber. Publishes 'ready' (with the set of services it has seen) every `period`
        until released; afterwards a background task answers any peer whose ready does not list `me` yet, so late
        joiners are released too. TimeoutError names who is missing."""
        from services.mesh.barrier import run_barrier  # small module, kept apart for readability

        await run_barrier(self, run, me, set(expected), timeout, list(publishers), period)

    def spawn(self, coro) -> asyncio.Task:
        """A background task owned by the node, cancelled when the node closes."""
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def _convert(self, sample: zenoh.Sample, decode: bool) -> Received | None:
        """Sample -> Received, or None (counted and logged) when the payload or attachment is bad."""
        try:
            key = str(sample.key_expr)
            raw = sample.payload.to_bytes()
            att = sample.attachment
            att = att.to_bytes() if att is not None else b""
            if len(att) != 8:
                self._bad(key, f"attachment must be 8 bytes (int64 LE ns), got {len(att)}", "bad attachment")
                return None
            msg = None
            if decode:
                kind = self._kinds.get(key, _UNSEEN)
                if kind is _UNSEEN:
                    kind = messages.kind_for_key(key)
                    if len(self._kinds) < KIND_CACHE:
                        self._kinds[key] = kind
                if kind is None:
                    self._bad(key, "no message kind for this key", "unknown key")
                    return None
                try:
                    msg = messages.decode(kind, raw)
                except messages.MessageError as exc:
                    self._bad(key, str(exc), "undecodable")
                    return None
            return Received(key, msg, _T.unpack(att)[0], raw)
        except Exception as exc:  # zenoh would print and swallow it
            self._callback_error(exc)
            return None

    # --- error accounting (any thread) --------------------------------------------------------------------
    def _bad(self, key: str, reason: str, category: str = "undecodable") -> None:
        self.rejected.count(key, category)
        with self._lock:
            n = self.bad_counts[key] = self.bad_counts.get(key, 0) + 1
            now = wall_seconds()
            last = self._bad_logged.get(key)
            if last is not None and now - last < BAD_LOG_PERIOD_S:
                return
            self._bad_logged[key] = now
        log.warning("%s: dropped bad payload on %s (%d so far): %s", self.name, key, n, reason)

    def _callback_error(self, exc: BaseException) -> None:
        with self._lock:
            self.callback_errors += 1
            n = self.callback_errors
        if n == 1 or n % 1000 == 0:
            log.error("%s: error in zenoh callback (%d so far): %r", self.name, n, exc)


def run_service(main: Callable[[], Any]) -> Any:
    """`asyncio.run(main())` with SIGTERM turned into cancellation, so every Node closes before exit."""
    import signal

    async def runner():
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        try:
            loop.add_signal_handler(signal.SIGTERM, task.cancel)
        except (NotImplementedError, RuntimeError):
            pass
        return await main()

    return asyncio.run(runner())
