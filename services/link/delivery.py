"""The receiving end of one link direction, shared by the in-process loop and the mesh services.

The link model runs where the message arrives (as netem on an ingress queue would): `LinkReceiver.arrive` applies
the seeded link core to each message in the order it was sent, and `Deliveries` holds the copies until the tick at
which they become visible (visible_tick). Times are integer ns, as on the wire, so the in-process loop and the
mesh compute from identical numbers.

`arrive` first judges the message (`Rejected`, the message's fault, counted in `rejected`): the wrong type, an
implausible stamp or seq, a stamp older than the last one (netem needs non-decreasing send times), one further
ahead of the receiver's clock than the sender can legitimately be (`max_lead_ns`), and in lockstep (`strict_seq`)
any seq but the next one (the sender's stream is in order and reliable per hop).
"""
from __future__ import annotations

import heapq
import math

from services import graph
from services.clock import from_ns, to_ns
from services.messages import KINDS, LinkStats, Lost
from services.rejects import Rejected, check_message

from . import visible_tick
from .clock_model import make_clock
from .config import LinkConfig
from .netem import Link, make_link


_NONE: tuple = ()


class Deliveries:
    """Delivered copies waiting for the tick at which they become visible."""

    def __init__(self, dt: float):
        self.dt = dt
        self._heap: list = []
        self._n = 0  # tie-breaker: heap order never compares messages

    def add(self, msg, t_d_ns: int, t_s_ns: int | None = None) -> None:
        """t_s_ns: the true send time (default the message's stamp, when the sender's clock is the run's)."""
        t_s_ns = msg.stamp_ns if t_s_ns is None else t_s_ns
        tick = visible_tick(from_ns(t_d_ns), from_ns(t_s_ns), self.dt)
        heapq.heappush(self._heap, (tick, t_d_ns, self._n, msg))
        self._n += 1

    def due(self, k: int) -> list:
        """Messages visible at tick k not handed out before, in delivery order."""
        return [msg for msg, _ in self.due_timed(k)]

    def due_timed(self, k: int) -> list:
        """(message, delivery time in ns of the run's clock) visible at tick k, in delivery order."""
        h = self._heap
        if not h or h[0][0] > k:
            return _NONE  # most ticks: nothing new (read every tick, by both executors)
        out = []
        while h and h[0][0] <= k:
            item = heapq.heappop(h)
            out.append((item[3], item[1]))
        return out


STATS_EVERY = 250  # sent messages between two LinkStats reports


class LinkReceiver:
    """The link model at the receiving end, plus the notices that end publishes for a recorder (a Lost per
    lost message, LinkStats every STATS_EVERY messages): the mesh's LinkEnd and the in-process tap share them."""

    def __init__(self, link: Link, dt: float, direction: str = "up", send_ns=None, *, strict_seq: bool = True,
                 max_lead_ns: int | None = None):
        """send_ns: the sender's stamp -> true send time (ns); None when the sender writes the run's time."""
        self.link = link
        self._send_ns = send_ns
        self.direction = direction
        self.deliveries = Deliveries(dt)
        self.arrived_through = -1  # highest sender seq that has arrived (the sender's stream is in order)
        self.last_stamp_ns = 0
        self.strict_seq = strict_seq
        self.max_lead_ns = max_lead_ns
        self.rejected: dict[str, int] = {}  # reason -> messages refused
        self._cls = KINDS[graph.TOPICS[graph.LINKS[direction][0]].kind]
        self._last_stamp = -1
        self._lost_seq = 0
        self._stats_seq = 0

    def check(self, msg, nbytes, now_ns: int | None = None) -> None:
        """Raise Rejected (and count it) unless the link may take `msg` now (the receiver's clock at now_ns)."""
        try:
            check_message(msg, self._cls)
            if type(nbytes) is not int or nbytes < 0:
                raise Rejected("bad size", repr(nbytes))
            stamp, seq = msg.stamp_ns, msg.seq
            if stamp < self._last_stamp:
                raise Rejected("stale stamp", f"{stamp} after {self._last_stamp}")
            # A stamp from the future is refused as such whatever its seq (checked before the seq, so the reason
            # counted does not depend on when a forgery arrives).
            sent = stamp if self._send_ns is None else self._send_ns(stamp)  # in the receiver's clock
            if self.max_lead_ns is not None and now_ns is not None and sent > now_ns + self.max_lead_ns:
                raise Rejected("future stamp", f"{stamp} ns, receiver at {now_ns} ns")
            if self.strict_seq:
                if seq <= self.arrived_through:
                    raise Rejected("duplicate seq", f"{seq} after {self.arrived_through}")
                if seq != self.arrived_through + 1:
                    raise Rejected("seq gap", f"{seq} after {self.arrived_through}")
            elif stamp == self._last_stamp and seq == self.arrived_through:
                raise Rejected("duplicate seq", str(seq))
        except Rejected as exc:
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            raise

    def arrive(self, msg, nbytes: int, now_ns: int | None = None, put_ns: int | None = None) -> list[int]:
        """Apply the link to a message sent at msg.stamp_ns, or at `put_ns` if it was put later than its stamp
        says (wall clock: a sender catching up after a hang; never later than `now_ns`); returns its delivery
        times in ns ([] = lost). Raises Rejected (counted) for a message the link must not take (see check)."""
        self.check(msg, nbytes, now_ns)
        self._last_stamp = msg.stamp_ns
        t_s_ns = msg.stamp_ns if self._send_ns is None else self._send_ns(msg.stamp_ns)
        if put_ns is not None:
            t_s_ns = max(t_s_ns, put_ns if now_ns is None else min(put_ns, now_ns))
        copies = list(map(to_ns, self.link.send(from_ns(t_s_ns), nbytes)))
        for t_d_ns in copies:
            self.deliveries.add(msg, t_d_ns, t_s_ns)
        self.arrived_through = max(self.arrived_through, msg.seq) if not self.strict_seq else msg.seq
        self.last_stamp_ns = t_s_ns
        return copies

    def due(self, k: int) -> list:
        return self.deliveries.due(k)

    def due_timed(self, k: int) -> list:
        return self.deliveries.due_timed(k)

    def lost_notice(self, msg) -> Lost:
        notice = Lost(stamp_ns=msg.stamp_ns, seq=self._lost_seq, lost_seq=msg.seq)
        self._lost_seq += 1
        return notice

    def stats_due(self) -> bool:
        return self.link.stats.sent % STATS_EVERY == 0

    def stats_message(self, t_ns: int) -> LinkStats:
        msg = LinkStats(stamp_ns=t_ns, seq=self._stats_seq, direction=self.direction, **self.link.stats_dict())
        self._stats_seq += 1
        return msg


def min_latency(config: LinkConfig) -> float:
    """A delay no message on this link can beat (s): the lockstep's lookahead. Conservative: netem's tables are
    clipped at 4 sigma, reordering sends some messages at once."""
    if config.reorder > 0:
        return 0.0
    spread = config.jitter if config.distribution == "uniform" else 4.0 * config.jitter
    return max(0.0, config.delay - spread)


def lookahead_ticks(config: LinkConfig, dt: float) -> int:
    """A message sent at tick j is never visible before tick j + lookahead (at least 1, docs/conventions.md)."""
    return max(1, math.floor(min_latency(config) / dt + 1e-6))


def make_receiver(opts, direction: str, link: Link | None = None, **checks) -> LinkReceiver:
    """One direction's receiving end for the run's options; the down link's sender (the ground) stamps in its own
    clock. `checks`: LinkReceiver's strict_seq and max_lead_ns (the mesh's guards against hostile stamps)."""
    link = link or make_link(opts, direction)
    clock = make_clock(opts)
    send_ns = clock.true_ns if direction == "down" and not clock.identity else None
    return LinkReceiver(link, opts.dt, direction, send_ns, **checks)
