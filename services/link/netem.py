"""One direction of the emulated link, after Linux netem's enqueue logic, in pure Python.

`Link.send(t_s, nbytes)` returns the delivery times of one message. Per message it draws exactly
`DRAWS_PER_MESSAGE` uniforms in a fixed order (duplicate, loss, GE loss-in-state, then reorder and delay for the
original and for a duplicate), whether or not they are used, so a seed fixes the whole run whatever the config.
They are drawn BLOCK messages at a time: numpy's Generator gives the same stream in blocks as one call per message.
"""
from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from services.seeding import rng

from .config import LinkConfig
from .crandom import CorrelatedUniform

DRAWS_PER_MESSAGE = 7
BLOCK = 256  # messages whose draws are taken in one call (a call per message cost a third of `send`)

# Delay histogram bins: counts[i] holds delays in [EDGES[i], EDGES[i+1]); the last count holds delays >= EDGES[-1].
HIST_EDGES_S = (0.0, 0.01, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0)

_TABLE_LIMIT = 4.0  # netem's tables are s16 scaled by 8192: values are clipped to +-4 sigma
_PHI_INV = NormalDist().inv_cdf


def _pareto(v: float) -> float:
    # netem's pareto table: Pareto(x_m=1, alpha=3) shifted to mean 0 and scaled by 4/3, clipped at 4.
    if v >= 1.0:
        return _TABLE_LIMIT
    return min(((1.0 - v) ** (-1.0 / 3.0) - 1.5) * (4.0 / 3.0), _TABLE_LIMIT)


def _normal(v: float) -> float:
    if v <= 0.0 or v >= 1.0:
        return -_TABLE_LIMIT if v <= 0.0 else _TABLE_LIMIT
    return max(-_TABLE_LIMIT, min(_PHI_INV(v), _TABLE_LIMIT))


def table_value(distribution: str, v: float) -> float:
    """netem's table lookup as a quantile function: the standardised delay offset for a uniform v in [0, 1)."""
    if distribution == "uniform":
        return 2.0 * v - 1.0
    if distribution == "normal":
        return _normal(v)
    if distribution == "pareto":
        return _pareto(v)
    # paretonormal: netem mixes the two tables entry by entry, (normal + 3 * pareto) / 4 at the same quantile.
    return max(-_TABLE_LIMIT, min((_normal(v) + 3.0 * _pareto(v)) / 4.0, _TABLE_LIMIT))


@dataclass
class LinkStatsCounter:
    """Cumulative counters, of messages or of their copies: delivered == sent - dropped + duplicated."""

    sent: int = 0  # messages
    delivered: int = 0  # copies delivered
    dropped: int = 0  # messages with no copy delivered
    duplicated: int = 0  # messages with two copies delivered
    reordered: int = 0  # messages whose first copy came before the first copy of one sent earlier
    loss_drops: int = 0  # copies dropped by random loss,
    queue_drops: int = 0  # by a full queue,
    outage_drops: int = 0  # by an outage
    delay_sum_s: float = 0.0  # s, over the copies delivered (mean_delay_s)
    hist_counts: list[int] = field(default_factory=lambda: [0] * len(HIST_EDGES_S))

    @property
    def mean_delay_s(self) -> float:
        return self.delay_sum_s / self.delivered if self.delivered else 0.0


class Link:
    """One direction of the link. `rng` must be this link's own stream (services.seeding.rng(seed, "link/up"))."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator):
        if not isinstance(config, LinkConfig):
            raise TypeError(f"config must be a LinkConfig, got {type(config).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        c = config
        self.config = c
        self._rng = rng
        self._dup = CorrelatedUniform(c.duplicate_correlation)
        self._loss = CorrelatedUniform(c.loss_correlation)
        self._reorder = CorrelatedUniform(c.reorder_correlation)
        self._delay = CorrelatedUniform(c.delay_correlation)
        self._gap = c.gap if c.gap > 0 else (1 if c.reorder > 0 else 0)
        self._counter = 0  # netem's reorder counter: packets delayed since the last one sent at once
        self._ge_bad = False
        self._pending: list[float] = []  # heap of delivery times still in the link (netem's queue length)
        self._tail = -math.inf  # latest delivery time in the rate queue (netem's "last packet")
        self._last_delivery = -math.inf
        self._last_first = -math.inf  # latest first-copy delivery among earlier messages (for `reordered`)
        self._t_last = -math.inf
        self.stats = LinkStatsCounter()
        self._u: list[float] = []  # the block of uniforms being used, and the next message's first one
        self._ui = 0
        self._may_lose = c.loss_model != "bernoulli" or c.loss > 0  # else `_lost` is False and draws nothing

    def send(self, t_s: float, nbytes: int = 100) -> list[float]:
        """Delivery times (ascending) of one message sent at t_s: [] lost, two entries duplicated."""
        if not math.isfinite(t_s) or t_s < self._t_last:
            raise ValueError(f"send time must be finite and non-decreasing: got {t_s} after {self._t_last}")
        if type(nbytes) is not int and (isinstance(nbytes, bool) or not isinstance(nbytes, (int, np.integer))) \
                or nbytes < 0:
            raise ValueError(f"nbytes must be a non-negative integer, got {nbytes!r}")
        self._t_last = t_s
        c = self.config
        u, i = self._u, self._ui
        if i == len(u):
            self._u = u = self._rng.random(DRAWS_PER_MESSAGE * BLOCK).tolist()
            i = 0
        self._ui = i + DRAWS_PER_MESSAGE
        stats = self.stats
        stats.sent += 1

        duplicated = c.duplicate > 0 and self._dup.next(u[i]) < c.duplicate / 100.0
        if self._may_lose and self._lost(u[i + 1], u[i + 2]):
            stats.loss_drops += 1
            copies = 0
        else:
            copies = 2 if duplicated else 1
        if copies and c.outages and self._in_outage(t_s):
            stats.outage_drops += copies  # a radio outage loses what is sent into it
            copies = 0
        out: list[float] = []
        for k in range(copies):
            t_d = self._enqueue(t_s, nbytes, u[i + 3 + 2 * k], u[i + 4 + 2 * k])
            if t_d is not None:
                out.append(t_d)
        if len(out) > 1:
            out.sort()
        self._account(t_s, out)
        return out

    def _lost(self, u_loss: float, u_state: float) -> bool:
        c = self.config
        if c.loss_model == "bernoulli":
            return c.loss > 0 and self._loss.next(u_loss) < c.loss / 100.0
        # Gilbert-Elliott as netem: the loss draw uses the current state, then the state moves.
        if self._ge_bad:
            lost = u_state < c.ge_1h / 100.0
            if u_loss < c.ge_r / 100.0:
                self._ge_bad = False
        else:
            lost = u_state < c.ge_1k / 100.0
            if u_loss < c.ge_p / 100.0:
                self._ge_bad = True
        return lost

    def _enqueue(self, t_s: float, nbytes: int, u_reorder: float, u_delay: float) -> float | None:
        c = self.config
        pending = self._pending
        while pending and pending[0] <= t_s:
            heapq.heappop(pending)
        if len(pending) >= c.limit:
            self.stats.queue_drops += 1
            return None
        if self._gap == 0 or self._counter < self._gap - 1 or self._reorder.next(u_reorder) >= c.reorder / 100.0:
            delay = c.delay
            if c.jitter > 0:
                delay += c.jitter * table_value(c.distribution, self._delay.next(u_delay))
            t_d = t_s + max(delay, 0.0)  # netem sends a negative delay at once
            if c.rate > 0:
                # netem: wait behind the last queued packet, then serialise.
                t_d = max(self._tail, t_d) + (nbytes + c.overhead) * 8.0 / c.rate
            self._counter += 1
            at_once = False
        else:
            t_d = t_s  # netem's reorder: this one goes out at once, ahead of the queue
            self._counter = 0
            at_once = True
        if c.fifo:
            t_d = max(t_d, self._last_delivery)
        if c.outages and self._in_outage(t_d):
            self.stats.outage_drops += 1
            return None
        if c.rate > 0 and not at_once:
            self._tail = max(self._tail, t_d)
        self._last_delivery = max(self._last_delivery, t_d)
        heapq.heappush(pending, t_d)
        return t_d

    def _in_outage(self, t: float) -> bool:
        return any(t1 <= t < t2 for t1, t2 in self.config.outages)

    def _account(self, t_s: float, out: list[float]) -> None:
        s = self.stats
        if not out:
            s.dropped += 1
            return
        first = out[0]
        if len(out) > 1:
            s.duplicated += 1
        if first < self._last_first:
            s.reordered += 1
        else:
            self._last_first = first
        counts = s.hist_counts
        for t_d in out:
            delay = t_d - t_s
            s.delivered += 1
            s.delay_sum_s += delay
            counts[bisect.bisect_right(HIST_EDGES_S, delay) - 1] += 1

    def stats_dict(self) -> dict:
        """The LinkStats payload fields (without direction, stamp_ns, seq)."""
        s = self.stats
        return {
            "sent": s.sent,
            "delivered": s.delivered,
            "dropped": s.dropped,
            "duplicated": s.duplicated,
            "reordered": s.reordered,
            "mean_delay_s": s.mean_delay_s,
            "hist_edges_s": list(HIST_EDGES_S),
            "hist_counts": list(s.hist_counts),
        }


def make_link(opts, direction: str) -> Link:
    """One direction's link core ("up" or "down"), seeded from the run's options."""
    return Link(getattr(opts.link, direction), rng(opts.seed, f"link-{direction}"))
