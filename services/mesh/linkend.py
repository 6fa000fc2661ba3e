"""The receiving end of one link direction on the mesh: the pure LinkReceiver plus what the recorder sees.

Every arriving message goes through the link model in the order it was sent. Each delivered copy is published on
the delivered-side key (payload byte for byte, attachment = delivery time), a lost one as a Lost notice, and
LinkStats every STATS_EVERY messages (services/link/delivery.py). Sim clock: published at once, stamped with the
(possibly future) delivery time. Wall clock: each copy is published when its delivery time comes.
"""
from __future__ import annotations

import asyncio

from services import graph
from services.compose import make_receiver
from services.link.delivery import lookahead_ticks


class LinkEnd:
    def __init__(self, shell, direction: str):
        opts = shell.opts
        self.shell = shell
        self.direction = direction
        self.receiver = make_receiver(opts, direction)
        self.lookahead = lookahead_ticks(getattr(opts.link, direction), opts.dt)
        src, dst = graph.LINKS[direction]
        self.inp = shell.subscribe(src)
        self.out = shell.publisher(dst, required=False)
        self.lost_pub = shell.publisher(graph.LOST[direction], required=False)
        self.stats_pub = shell.publisher(graph.STATS[direction], required=False)

    def take(self, item) -> None:
        msg = item.msg
        copies = self.receiver.arrive(msg, len(item.raw))
        if not copies:
            self.lost_pub.put(self.receiver.lost_notice(msg), msg.stamp_ns)
        for t_d_ns in copies:
            if self.shell.lockstep:
                self.out.put_raw(item.raw, t_d_ns)
            else:
                delay = t_d_ns * 1e-9 - self.shell.clock.now()
                asyncio.get_running_loop().call_later(max(0.0, delay), self.out.put_raw, item.raw, t_d_ns)
        if self.receiver.stats_due():
            self.publish_stats()

    def drain(self) -> None:
        for item in self.inp.drain():
            self.take(item)

    async def wait_through(self, seq: int, recv) -> None:
        """Lockstep: block until the sender's message `seq` has arrived (its stream is in order)."""
        while self.receiver.arrived_through < seq:
            self.take(await recv(self.inp, f"{self.direction}-link message {seq}"))

    async def wait_visible(self, k: int, every: int, recv) -> None:
        """Lockstep: block until every message that could be visible at tick k has arrived. The sender sends one
        every `every` ticks (seq = tick // every), and none sent less than `lookahead` ticks ago can be visible."""
        sent_by = k - self.lookahead
        if sent_by >= 0:
            await self.wait_through(sent_by // every, recv)

    async def finish(self, total: int, recv) -> None:
        """End of run: every message the sender sent goes through the link (so its statistics are complete),
        then the final statistics report."""
        if self.shell.lockstep:
            await self.wait_through(total - 1, recv)
        self.drain()
        self.publish_stats()

    def due(self, k: int) -> list:
        return self.receiver.due(k)

    def due_timed(self, k: int) -> list:
        """(message, delivery time ns) visible at tick k."""
        return self.receiver.due_timed(k)

    def publish_stats(self) -> None:
        t_ns = self.receiver.last_stamp_ns
        self.stats_pub.put(self.receiver.stats_message(t_ns), t_ns)
