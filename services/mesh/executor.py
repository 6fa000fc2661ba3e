"""The mesh executor: one service's node (services/schedule.py) on its shell, the body every service shares.

Per tick it runs the node's steps in the schedule's order (graph.SCHEDULE), each step's inputs read off the mesh
and its outputs published; the node's link receiving end (mesh/linkend.py) runs in the same loop. What a port
waits for (docs/schedule.md):

- TICK (the onboard's pose k): the next valid message, in both clocks; in lockstep it must carry seq k.
- ACTUATION (the plant's command): lockstep, the command of tick j = k - actuation_delay (none before tick 0);
  wall clock, every valid command that has arrived by the tick's deadline (t_k; t_k + dt/2 with no actuation
  delay), into the plant's FIFO, which flies the newest computed for a tick <= j.
- VISIBLE (a link's deliveries): lockstep, first every message the sender put that can be visible at k.

A node with no TICK input is paced: in wall clock it starts each of its ticks at t_k (the plant, the ground).
Wall clock, one deadline miss per tick at most: a paced tick started a whole period late, a command flown that is
not its tick's own (the plant), or a command put after it was due at the plant (the onboard). Lockstep outputs are
stamped with their tick's time, wall clock ones with the time they are put; faults carry their own.
"""
from __future__ import annotations

from services import graph
from services.clock import to_ns, wall_seconds
from services.messages import KINDS
from services.mesh.linkend import LinkEnd
from services.mesh.shell import recv, recv_valid
from services.rejects import Rejected, check_message

WHAT = {"cmd": "command for tick"}  # how a lockstep wait names what it awaits (else the message kind)


class Extras:
    """What a service adds around its node, beyond the schedule: the base adds nothing."""

    def setup(self, shell, node, pubs: dict) -> None:
        """Before the start-up barrier; `pubs`: the node's publishers by key."""

    def first_tick(self, shell, node) -> int:
        return 0

    def after(self, shell, node, k: int, now: float, late: bool) -> None:
        """After the node's steps at tick k; `now` the clock's time after its last step."""

    def done(self, loop_wall_s: float) -> dict:
        return {}


def _required(key: str) -> bool:
    """The start-up barrier waits for a reader of the keys another service steps on (not faults, estimates)."""
    return any(r in graph.SERVICES for r in graph.TOPICS[key].readers)


async def drive(shell, node, extras: Extras | None = None) -> None:
    """Run `node` (the service's, graph.steps_of(shell.name)) for the whole flight, then report and say done."""
    extras = extras or Extras()
    opts = shell.opts
    steps = graph.steps_of(shell.name)
    pubs = {key: shell.publisher(key, required=_required(key))
            for step in steps for key in step.outputs if key in node.outputs}
    subs = {p.key: shell.subscribe(p.key) for step in steps for p in step.inputs if p.wait != graph.VISIBLE}
    direction = graph.link_at(shell.name)
    link = LinkEnd(shell, direction) if direction else None
    if link is not None:
        shell.track(link.node.delivered, node.rejected)
    extras.setup(shell, node, pubs)
    await shell.start()
    lockstep, clock = shell.lockstep, shell.clock
    n, dt, every, delay = opts.n_ticks, opts.dt, opts.gps_every, opts.actuation_delay
    stride = every if all(s.sampled for s in steps) else 1
    paced = not any(p.wait == graph.TICK for s in steps for p in s.inputs)
    due_after = max(delay, 0.5) * dt  # when the plant flies a tick's command
    plan = [(s.sampled, getattr(node, s.name), [(p, subs.get(p.key), *_kind(p.key)) for p in s.inputs],
             graph.CMD in s.outputs, any(p.wait == graph.ACTUATION for p in s.inputs)) for s in steps]
    k0 = extras.first_tick(shell, node)
    loop_start = wall_seconds()
    for k in range(k0, n, stride):
        t = k * dt
        late = False
        if paced and not lockstep:
            await clock.sleep_until(t)
            late = clock.now() > t + stride * dt  # this tick started after the next one was due
        now = t
        for sampled, run, ports, commands, actuated in plan:
            if sampled and k % every:
                continue
            inputs = {}
            for port, sub, cls, what in ports:
                if sub is None:  # VISIBLE
                    inputs[port.key] = await link.visible(k, recv)
                else:
                    inputs[port.key] = await _read(shell, sub, port.wait, k, delay, cls, what)
            out = run(k, inputs)
            if lockstep:
                t_ns = to_ns(t)
            else:
                now = clock.now()
                t_ns = to_ns(now)
                if commands and now > t + due_after:
                    late = True
                if actuated and not node.on_time:  # the plant held the command before over
                    late = True
            for key, msg in out:
                if key in graph.FAULTS:
                    shell.put_faults(pubs[key], [msg])
                else:
                    pubs[key].put(msg, t_ns)
        if not lockstep:
            shell.deadline_misses += late
        extras.after(shell, node, k, now, late)
    loop_wall = wall_seconds() - loop_start  # the run itself, start-up excluded (the in-process figure's scope)
    if link is not None:
        await link.finish(recv)
    if node.report() is not None:
        await shell.report(*node.report())
    extra = node.done()
    if link is not None:
        extra[f"link_{direction}"] = link.receiver.link.stats_dict()
    shell.done({**extra, **extras.done(loop_wall)})
    await shell.confirmed()


def _kind(key: str):
    """A key's message class, and how a lockstep wait names it."""
    kind = graph.TOPICS[key].kind
    return KINDS[kind], WHAT.get(kind, kind)


async def _read(shell, sub, wait: str, k: int, delay: int, cls, what: str):
    """A TICK or ACTUATION input of the step at tick k, off the mesh."""
    if wait == graph.TICK:  # one per tick, in order, both clocks
        return (await recv_valid(shell, sub, f"{what} {k}", cls, k)).msg
    j = k - delay  # ACTUATION: the command that takes effect now was computed at tick j
    if j < 0:
        return []
    if shell.lockstep:
        return [(await recv_valid(shell, sub, f"{what} {j}", cls, j)).msg]
    if delay == 0:
        await shell.clock.sleep_until(k * shell.opts.dt + 0.5 * shell.opts.dt)
    valid = []
    for item in sub.drain():
        try:
            check_message(item.msg, cls)
            valid.append(item.msg)
        except Rejected as exc:
            shell.rejections.reject(item.key, exc)
    return valid
