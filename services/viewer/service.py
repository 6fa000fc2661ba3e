"""`python -m services.viewer --run RUN --options FILE --live [HOST:]PORT`: the viewer service.

A peer like the logger (identity "viewer", graph.OBSERVERS) but outside the flight: it is in nobody's --expect,
joins no barrier and announces no data keys, so nothing waits for it and the logger does not drain it. It serves
the /view/* channels of services/viewer/core.py on a Foxglove WebSocket server.

Never in the way of the flight:
- it subscribes to the run's keys only while some Foxglove client is subscribed (no client: no traffic to it);
- in sim clock it subscribes DUTY_ON_S of every DUTY_PERIOD_S only (every message to a subscriber costs the
  publisher a send in the lockstep), faults always;
- each key is read from a zenoh ring buffer (RingChannel) that overwrites the oldest sample when the viewer falls
  behind, so a slow viewer never pushes back on a publisher; the overwritten ones are counted from seq gaps. In a
  fast sim-clock run small rings thin every key (faults aside) to RING_SIM per look; at 1x the rings hold more
  than a second;
- foxglove-sdk drops the oldest message for a client whose queue is full (it never blocks).
It ends when every expected flight service is done (or the launcher says stop) and reports in its done status
(ctl/viewer): served messages per topic, clients, overwritten samples per key, bad payloads.

Start-up: it publishes Status(state="serving", message=<ws url>) every READY_PERIOD_S until it has heard from a
flight service; the launcher starts the flight after the first one (services/viewer/hook.py).
"""
from __future__ import annotations

import argparse
import asyncio
import os
import sys

from services import graph
from services import messages
from services.clock import wall_seconds
from services.mesh.node import Node
from services.mesh.shell import add_run_args, run
from services.mesh.tap import untap
from services.viewer.core import CHANNELS, ViewCore
from services.viewer.server import LiveServer, parse_address

ME = "viewer"
SERVING = "serving"
POLL_S = 0.02  # how often the rings are read (50 Hz: the pose rate at 1x)
# Ring sizes. Sim clock: the run goes many times 1x, so a ring of RING_SIM per key thins each key to at most
# RING_SIM per look (the viewer's and the client's work stay small). Wall clock: more than a second of each key.
# Faults are never thinned.
RING_SIM = 6
DUTY_PERIOD_S, DUTY_ON_S = 0.2, 0.04  # sim clock: subscribed 20 % of the time (class Duty)
RING_WALL = 1024
RING_FAULTS = 1024
FAULT_KEYS = graph.FAULTS
TAP_KEYS = graph.TAP_KEYS
IDLE_S = 1.0  # undeclare the subscribers this long after the last client subscription went away
READY_PERIOD_S = 0.1
STALE_S = 30.0  # no status from any flight service for this long: the run is gone
NO_GAP_COUNT = tuple(dst for _src, dst in graph.LINKS.values())  # delivered keys: link loss and reordering
NICE = 10  # on a busy machine the flight's processes go first; the view may lag, the flight may not


class Feed:
    """Ring-buffer subscribers on the core's keys, declared only while wanted."""

    def __init__(self, node: Node, run: str, suffixes: list[str], ring: int, rejected):
        self.node = node
        self.ring = ring
        self.run = run
        self.prefix = messages.key(run, "")
        self.suffixes = suffixes
        self.rejected = rejected  # a tap's refused entries (services/mesh/tap.py), in the viewer's done report
        self._subs: list[tuple[str, object]] = []
        self._last_seq: dict[str, int] = {}
        self.overwritten: dict[str, int] = {}
        self.received = 0

    @property
    def declared(self) -> bool:
        return bool(self._subs)

    def declare(self) -> None:
        if self._subs:
            return
        self._last_seq.clear()  # a gap across an idle period is not a drop
        for s in self.suffixes:
            cap = RING_FAULTS if s in FAULT_KEYS else self.ring
            self._subs.append((s, self.node.ring(messages.key(self.run, s), cap)))

    def undeclare(self) -> None:
        subs, self._subs = self._subs, []
        for _s, sub in subs:
            sub.undeclare()

    def drain(self):
        """(suffix, Received) of everything in the rings, key by key; bad payloads are counted by the node. A tap
        (sim clock) is unpacked into its keys, each thinned to the ring's size as if it had its own ring."""
        out = []
        for suffix, sub in self._subs:
            tap = suffix in TAP_KEYS
            got: dict[str, list] = {}
            for item in sub.drain():
                if tap:
                    for it in untap(item, self.prefix, self.rejected):
                        got.setdefault(it.key[len(self.prefix):], []).append(it)
                else:
                    got.setdefault(suffix, []).append(item)
            for key, items in got.items():
                out += self._gaps(key, items[-self.ring:] if tap else items)
        self.received += len(out)
        return out

    def _gaps(self, suffix: str, items: list):
        last = self._last_seq.get(suffix)
        for item in items:
            seq = item.msg.seq
            if last is not None and seq > last + 1 and suffix not in NO_GAP_COUNT:
                self.overwritten[suffix] = self.overwritten.get(suffix, 0) + seq - last - 1
            last = seq if last is None else max(last, seq)
            yield suffix, item
        if last is not None:
            self._last_seq[suffix] = last


class Duty:
    """Sim clock: the run's keys are subscribed DUTY_ON_S out of every DUTY_PERIOD_S of wall time. Every message
    to a subscriber costs its publisher a send on the flight's critical path, so a sampled view keeps the cost of
    watching a run that goes many times 1x small; at 1x (wall clock) always on."""

    def __init__(self, sampled: bool):
        self.sampled = sampled
        self.on_s = 0.0
        self._last: float | None = None

    def on(self, now: float) -> bool:
        phase = not self.sampled or now % DUTY_PERIOD_S < DUTY_ON_S
        if phase and self._last is not None:
            self.on_s += min(now - self._last, POLL_S * 2)
        self._last = now if phase else None
        return phase


class EndOfRun:
    """Over when every expected flight service reported done or error, or the launcher said stop."""

    def __init__(self, expected, now: float):
        self.expected = set(expected) - set(graph.OBSERVERS)
        self.done: set[str] = set()
        self.plant_heard = False  # the launcher starts the plant once it has seen the viewer serve
        self.stop = False
        self.last_heard = now

    def on_status(self, st: messages.Status, now: float) -> None:
        if st.service == "launcher" and st.state == "stop":
            self.stop = True
        elif st.service in self.expected:
            self.plant_heard = self.plant_heard or st.service == "plant"
            self.last_heard = now
            if st.state in ("done", "error"):
                self.done.add(st.service)

    def over(self, now: float) -> str | None:
        if self.stop:
            return "stopped by launcher"
        if self.expected <= self.done:
            return "flight done"
        if now - self.last_heard > STALE_S:
            return f"no status from the flight for {STALE_S:.0f} s"
        return None


async def serve(shell) -> int:
    """The viewer's body on its shell (services/mesh/shell.py): the node, options and done report are the shell's;
    the live server, the rings and the end of the view are the viewer's."""
    args, opts = shell.args, shell.opts
    host, port = parse_address(args.live)
    core = ViewCore(opts.path, opts.run_seconds)
    server = LiveServer(host, port, {t: (s["title"], s) for t, s in CHANNELS.items()})
    print(f"{ME}: Foxglove live view on ws://{host}:{server.port}", file=sys.stderr, flush=True)
    # In sim clock with a logger the flight sends the logger its data keys in Tap batches: the view reads those
    # rather than add a subscriber on the lockstep's critical path.
    tapped = shell.lockstep and opts.logger and "logger" in shell.expected
    try:
        report = await _view(shell, server, core, tapped)
    finally:
        server.close()
    print(f"{ME}: served {sum(report['served'].values())} messages to {report['clients']} client(s); "
          f"overwritten {sum(report['overwritten'].values())} ({report['reason']})", file=sys.stderr)
    return 0


async def _view(shell, server: LiveServer, core: ViewCore, tapped: bool) -> dict:
    node, run = shell.node, shell.run
    keys = core.keys()
    faults = Feed(node, run, [k for k in keys if k in FAULT_KEYS], RING_FAULTS, shell.rejections)
    data = [k for k in keys if k not in FAULT_KEYS and not (tapped and k in graph.TAPPED)]
    feed = Feed(node, run, data + (list(TAP_KEYS) if tapped else []), RING_SIM if shell.lockstep else RING_WALL,
                shell.rejections)
    duty = Duty(shell.lockstep)
    ctl = node.subscribe(messages.key(run, graph.ctl("*")))
    end = EndOfRun(shell.expected, wall_seconds())
    url = f"ws://{server.host}:{server.port}"
    next_ready = 0.0
    idle_since = None
    log = server.log
    feed_core = core.feed
    errors = 0
    try:
        while True:
            now = wall_seconds()
            for item in ctl.drain():
                end.on_status(item.msg, now)
            reason = end.over(now)
            if reason:
                break
            if not end.plant_heard and now >= next_ready:
                shell.status(SERVING, url)
                next_ready = now + READY_PERIOD_S
            if server.subscribed:
                faults.declare()
                idle_since = None
                if duty.on(now):
                    feed.declare()
                elif feed.declared:  # sim clock, off-phase: take what came, stop the traffic
                    errors += _pass_on(feed.drain(), feed_core, log, errors)
                    feed.undeclare()
            elif faults.declared:
                idle_since = idle_since or now
                if now - idle_since > IDLE_S:
                    faults.undeclare()
                    feed.undeclare()
            errors += _pass_on(faults.drain() + feed.drain(), feed_core, log, errors)
            await asyncio.sleep(POLL_S)
    except asyncio.CancelledError:
        reason = "cancelled (SIGTERM/Ctrl-C)"
    errors += _pass_on(faults.drain() + feed.drain(), feed_core, log, errors)  # the flight's last messages
    faults.undeclare()
    feed.undeclare()
    report = {**server.report(), "received": feed.received + faults.received,
              "overwritten": {**feed.overwritten, **faults.overwritten}, "sampled_s": round(duty.on_s, 3),
              "bad": dict(node.bad_counts), "errors": errors, "reason": reason, "url": url}
    shell.done(report)
    await shell.confirmed()  # let the put leave before the session closes
    return report


def _pass_on(items, feed_core, log, errors_so_far: int) -> int:
    """Core to server for a batch; returns the number of errors (a view error must never end the run)."""
    errors = 0
    for suffix, item in items:
        try:
            for topic, data in feed_core(suffix, item.msg, item.t_ns):
                log(topic, data, item.t_ns)
        except Exception as exc:
            errors += 1
            if errors_so_far + errors == 1:
                print(f"{ME}: error on {suffix}: {exc!r} (counted, the view goes on)", file=sys.stderr)
    return errors


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.viewer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_args(p)  # --run, --options, --out and --barrier-timeout (unused here), --expect, the zenoh ones
    p.add_argument("--live", required=True, metavar="[HOST:]PORT", help="serve Foxglove WebSocket here")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        os.nice(NICE)
    except OSError:
        pass
    run(ME, args, serve, observer=True)  # ends the process (services/mesh/shell.py)
    return 0
