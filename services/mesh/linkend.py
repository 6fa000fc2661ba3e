"""The receiving end of one link direction on the mesh: the pure LinkReceiver plus what the recorder sees.

Every arriving message goes through the link model in the order it was sent. Each delivered copy is published on
the delivered-side key (payload byte for byte, attachment = delivery time), a lost one as a Lost notice, and
LinkStats every STATS_EVERY messages. Sim clock: published at once, stamped with the (possibly future) delivery
time. Wall clock: each copy is published when its delivery time comes.
"""
from __future__ import annotations

import asyncio

from services.inprocess import make_links
from services.link.delivery import LinkReceiver, lookahead_ticks
from services.messages import LinkStats, Lost

STATS_EVERY = 250


class LinkEnd:
    def __init__(self, shell, direction: str, src: str, dst: str):
        opts = shell.opts
        up, down = make_links(opts)
        self.shell = shell
        self.direction = direction
        self.receiver = LinkReceiver(up if direction == "up" else down, opts.dt)
        self.lookahead = lookahead_ticks(getattr(opts.link, direction), opts.dt)
        self.inp = shell.subscribe(src)
        self.out = shell.publisher(dst, required=False)
        self.lost_pub = shell.publisher(f"{dst}/lost", required=False)
        self.stats_pub = shell.publisher(f"link/{direction}/stats", required=False)
        self._lost_seq = 0
        self._stats_seq = 0
        self._last_ns = 0

    def take(self, item) -> None:
        msg = item.msg
        self._last_ns = msg.stamp_ns
        copies = self.receiver.arrive(msg, len(item.raw))
        if not copies:
            self.lost_pub.put(Lost(stamp_ns=msg.stamp_ns, seq=self._lost_seq, lost_seq=msg.seq), msg.stamp_ns)
            self._lost_seq += 1
        for t_d_ns in copies:
            if self.shell.lockstep:
                self.out.put_raw(item.raw, t_d_ns)
            else:
                delay = t_d_ns * 1e-9 - self.shell.clock.now()
                asyncio.get_running_loop().call_later(max(0.0, delay), self.out.put_raw, item.raw, t_d_ns)
        if self.receiver.link.stats.sent % STATS_EVERY == 0:
            self.publish_stats()

    def drain(self) -> None:
        for item in self.inp.drain():
            self.take(item)

    async def wait_through(self, seq: int, recv) -> None:
        """Lockstep: block until the sender's message `seq` has arrived (its stream is in order)."""
        while self.receiver.arrived_through < seq:
            self.take(await recv(self.inp, f"{self.direction}-link message {seq}"))

    def due(self, k: int) -> list:
        return self.receiver.due(k)

    def publish_stats(self) -> None:
        t = self._last_ns
        msg = LinkStats(stamp_ns=t, seq=self._stats_seq, direction=self.direction,
                        **self.receiver.link.stats_dict())
        self._stats_seq += 1
        self.stats_pub.put(msg, t)
