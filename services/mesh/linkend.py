"""The receiving end of one link direction on the mesh: the schedule's LinkNode, fed off the mesh.

Every arriving message goes through the link model in the order it was sent. Each delivered copy is published on
the delivered-side key (payload byte for byte, attachment = delivery time), a lost one as a Lost notice, and
LinkStats every STATS_EVERY messages (services/link/delivery.py). Sim clock: published at once, stamped with the
(possibly future) delivery time. Wall clock: each copy is published when its delivery time comes, counted from
when the message was put (its attachment) if that is later than its stamp: a sender's backlog after a hang
arrives late, and the onboard judges it so (services/onboard/core.py).
"""
from __future__ import annotations

import asyncio
import logging

from services import graph
from services.clock import to_ns
from services.link.delivery import lookahead_ticks, make_receiver
from services.schedule import LinkNode
from services.rejects import Rejected

LEAD_SLACK_S = 1.0  # beyond the lockstep's bound on how far the sender may run ahead of this end


def max_lead_ns(opts) -> int:
    """How far ahead of the receiver's clock a sender's stamp can legitimately be (ns): in lockstep each side
    runs at most one link's lookahead plus one sampling period ahead of the other; on the wall clock the skew
    is the start-up's. Anything further is a forged or broken stamp."""
    ticks = lookahead_ticks(opts.link.up, opts.dt) + lookahead_ticks(opts.link.down, opts.dt) + 2 * opts.gps_every
    return to_ns(LEAD_SLACK_S + (ticks + 2) * opts.dt)

log = logging.getLogger("rotorlink.link")


class LinkEnd:
    """The mesh's side of a receiving end (schedule.LinkNode, the same node the in-process executor uses): takes
    the sender's messages off the mesh and publishes what the node puts out."""

    def __init__(self, shell, direction: str):
        opts = shell.opts
        self.shell = shell
        self.direction = direction
        receiver = make_receiver(opts, direction, strict_seq=shell.lockstep, max_lead_ns=max_lead_ns(opts))
        self.node = LinkNode(receiver, opts)
        self.receiver = receiver
        self._tick = 0  # lockstep: the tick this end is at (its clock for the future-stamp check)
        self.src_key = shell.key(self.node.sent)
        self.inp = shell.subscribe(self.node.sent)
        self.pubs = {key: shell.publisher(key, required=False)
                     for key in (self.node.delivered, self.node.lost, self.node.stats)}
        self._scheduled: set[asyncio.TimerHandle] = set()

    def take(self, item) -> None:
        lockstep = self.shell.lockstep
        now_ns = to_ns(self._tick * self.shell.opts.dt) if lockstep else to_ns(self.shell.clock.now())
        try:
            out = self.node.arrive(item.msg, len(item.raw), now_ns, None if lockstep else item.t_ns)
        except Rejected as exc:  # the message's fault: dropped, counted, the run goes on
            self.shell.rejections.reject(self.src_key, exc)
            return
        for key, msg, t_ns in out:
            if key != self.node.delivered:
                self.pubs[key].put(msg, t_ns)
            elif lockstep:
                self.pubs[key].put_raw(item.raw, t_ns)  # the payload byte for byte, at its delivery time
            else:
                delay = t_ns * 1e-9 - self.shell.clock.now()
                handle = asyncio.get_running_loop().call_later(max(0.0, delay), self._deliver, item.raw, t_ns)
                self._scheduled.add(handle)

    def _deliver(self, raw: bytes, t_d_ns: int) -> None:
        """Wall clock: a delivered copy whose time has come (never raises: it runs as a loop callback)."""
        if len(self._scheduled) > 256:  # forget the handles that have run
            now = asyncio.get_running_loop().time()
            self._scheduled = {h for h in self._scheduled if h.when() > now}
        try:
            self.pubs[self.node.delivered].put_raw(raw, t_d_ns)
        except Exception as exc:  # the session closing at the end of the run
            log.debug("%s link: delivery not published: %s", self.direction, exc)

    def drain(self) -> None:
        for item in self.inp.drain():
            self.take(item)

    async def wait_through(self, seq: int, recv) -> None:
        """Lockstep: block until the sender's message `seq` has arrived (its stream is in order)."""
        while self.receiver.arrived_through < seq:
            self.take(await recv(self.inp, f"{self.direction}-link message {seq}"))

    async def visible(self, k: int, recv) -> list:
        """The reader's input at tick k: (message, delivery time ns) visible then. Lockstep: first block until
        every message that can be visible at k has arrived (LinkNode.needed)."""
        if self.shell.lockstep:
            self._tick = max(self._tick, k)
            await self.wait_through(self.node.needed(k), recv)
        self.drain()
        return self.node.due(k)

    async def finish(self, recv) -> None:
        """End of run: every message the sender sent goes through the link (so its statistics are complete),
        then the final statistics report."""
        if self.shell.lockstep:
            await self.wait_through(self.node.total - 1, recv)
        self.drain()
        for handle in self._scheduled:  # wall clock: copies due after the end of the run are not delivered
            handle.cancel()
        key, msg, t_ns = self.node.final()
        self.pubs[key].put(msg, t_ns)
