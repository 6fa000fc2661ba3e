"""What every service shell shares: command line, options, clock, counted publishers, the done protocol.

A service is started as `python -m services.<name> --run RUN --options FILE.json [--listen/--connect ...]`;
FILE.json is the options tree the launcher wrote (services.options.build reads it), so a service can also be
started by hand on another machine. At the end each service publishes
Status(state="done", message={"published": {key: count}, "bad": {key: count}, "rejected": {key: {reason: n}}})
on ctl/<name>: the logger drains until it has recorded that many messages per key (believed only for keys the
service owns, services/graph.py); `rejected` counts the inputs it refused (services/rejects.py).

The observers (the logger and the viewer) run on the same shell: the same options, node,
credentials, barrier, rejection counting, done report and exit codes. They parse their own command line (the
logger's `record`, the viewer's `--live`) with `add_run_args`, start with `run`, and keep what they must write at
a stop: SIGTERM cancels their body (it closes its file) instead of ending the process at once.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import resource
import signal
import sys
import threading
import time
from typing import Callable, NamedTuple

import numpy as np

from services import graph, messages, reports
from services.clock import SimClock, WallClock, epoch_in, to_ns, wall_seconds
from services.mesh import placement, security
from services.mesh.node import BLOCK, DROP, Node, Pub, Subscription, run_service
from services.mesh.tap import TapSender
from services.mesh.security import SecurityError
from services.mesh.zconfig import add_zenoh_args, config_from_args
from services.options import OptionError, build
from services.usage import UsageError
from services.rejects import Rejected, Rejections, check_message

SERVICES = graph.SERVICES
STALL_S = 60.0  # a lockstep wait longer than this (wall) means a peer is gone
REPORT_ACK_S = 3.0  # how long a service waits for the launcher to confirm its report before it closes anyway
START_DELAY_S = 0.3  # wall clock: t = 0 this long after the plant's announcement, so everyone has it


class Stalled(RuntimeError):
    pass


def add_run_args(p: argparse.ArgumentParser, expect: str = ",".join(SERVICES)) -> argparse.ArgumentParser:
    """The arguments every service takes: the run, its options, the output directory, the peers, the zenoh ones."""
    p.add_argument("--run", required=True, help="run id: the key prefix rotorlink/<run>/")
    p.add_argument("--options", required=True, help="JSON options tree written by the launcher")
    p.add_argument("--out", default=".", help="run directory for this service's output files")
    p.add_argument("--expect", default=expect, help="comma-separated services to wait for at start-up")
    p.add_argument("--barrier-timeout", type=float, default=30.0, help="start-up barrier timeout, s")
    add_zenoh_args(p)
    return p


def parser(name: str, doc: str) -> argparse.ArgumentParser:
    p = add_run_args(argparse.ArgumentParser(prog=f"python -m services.{name}", description=doc))
    p.add_argument("--epoch", type=float, default=None,
                   help="wall clock: the run's t = 0 in Unix time (a service respawned mid-run; else the plant's)")
    p.add_argument("--ack-reports", action="store_true",
                   help="wait (up to REPORT_ACK_S) for the launcher to confirm each end-of-run report")
    p.add_argument("--rejoin", action="store_true",
                   help="wall clock: join a run in flight (respawned by the launcher): restore state, start now")
    p.add_argument("--cpus", default=None, metavar="N+M",
                   help="sim clock: run the lockstep loop on these CPUs (the launcher's placement)")
    return p


def read_options(path: str):
    """(the options tree as written, RunOptions built from it); OptionError names the file or the field."""
    try:
        with open(path) as f:
            tree = json.load(f)
    except (OSError, ValueError) as exc:
        raise OptionError(f"--options {path!r}: {exc}") from None
    return tree, build(tree)


def load_options(path: str):
    return read_options(path)[1]


class CountingPub:
    """A publisher that counts what it sent (for the logger's drain); with a `tap`, it also hands the logger a
    copy of each message (in sim clock the logger is not subscribed to the key itself)."""

    def __init__(self, pub: Pub, counts: dict, tap: TapSender | None = None, suffix: str = ""):
        self.pub = pub
        self.key = pub.key
        self._suffix = suffix
        self._counts = counts
        self._tap = tap
        counts.setdefault(pub.key, 0)

    def put(self, msg, t_ns: int) -> int:
        if self._tap is None:
            n = self.pub.put(msg, t_ns)
        else:
            data = messages.encode(msg)
            self.pub.put_raw(data, t_ns)
            self._tap.add(self._suffix, t_ns, data)
            n = len(data)
        self._counts[self.key] += 1
        return n

    def put_raw(self, data: bytes, t_ns: int) -> None:
        self.pub.put_raw(data, t_ns)
        if self._tap is not None:
            self._tap.add(self._suffix, t_ns, data)
        self._counts[self.key] += 1


class Shell:
    """One service's connection to the run: node, options, clock and bookkeeping."""

    def __init__(self, name: str, args, node: Node, observer: bool = False, composed: bool = False):
        self.name = name
        self.args = args
        self.node = node
        self.run = args.run
        self.observer = observer  # the logger, the viewer: outside the schedule, they record or show the flight
        # Sharing its process, node and event loop with other services (docs/mesh.md, "Composed processes"): no
        # read blocks the loop, and the shell checks the keys this service's identity may put and read.
        self.composed = composed
        self.tree, self.opts = read_options(args.options)
        try:
            self.cpus = placement.parse(getattr(args, "cpus", None))
        except ValueError as exc:
            raise OptionError(str(exc)) from None
        self.clock = WallClock() if self.opts.clock == "wall" else SimClock()
        self.lockstep = self.opts.clock == "sim"
        self.published: dict[str, int] = {}
        self.deadline_misses = 0  # wall clock: ticks whose input or turn came too late (see each service)
        self.rejections = Rejections(name)  # inputs this service refused, per key and reason
        self._tracked: list[tuple[str, dict]] = []
        self._required: list[Pub] = []  # publishers the barrier waits to see matched
        self._tap: TapSender | None = None
        self._acks = None
        self.expected = [s for s in args.expect.split(",") if s]
        self.aircraft_at_1x = not self.lockstep and name in graph.AIRCRAFT
        self.priority = _raise_priority(realtime=False) if self.aircraft_at_1x else None
        if not self.lockstep and getattr(args, "lowlatency", False) and not self.observer:
            logging.getLogger(name).warning("wall clock on the low-latency transport: a reader that stops reading "
                                            "can hold this service's puts (start it with --no-lowlatency)")
        # Wall times of the start-up phases and the end, for the run's timeline (bench_mesh prints it).
        self.phases = {"main": getattr(args, "t_main", None), "session": wall_seconds()}
        # A lockstep read blocks inside zenoh, and the start-up work (the LQR design, torch) runs outside the
        # event loop: no Python signal handler would run there. A flight service keeps nothing it must write at a
        # stop, so SIGTERM ends the process at once (the launcher removes the sockets) and a stop never waits. An
        # observer keeps run_service's handler: SIGTERM cancels its body, which closes its file first.
        if not self.observer and not composed:  # a composed process's host decides (run_composed)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if getattr(args, "ack_reports", False):
            self._acks = node.subscribe(self.key(graph.ctl("launcher")))

    def key(self, suffix: str) -> str:
        return messages.key(self.run, suffix)

    def publisher(self, suffix: str, required: bool = True, block: bool = False) -> CountingPub:
        """`required`: the start-up barrier waits until some subscriber matches it (not for optional outputs).
        In wall clock a put never waits on a congested link (DROP) unless `block` (after the flight)."""
        self._owns(suffix, security.owned(self.name), "put")
        tap = None
        if self.lockstep and suffix in graph.TAPPED and self.opts.logger and "logger" in self.expected:
            if self._tap is None:
                self._tap = TapSender(self.node.publisher(self.key(graph.tap(self.name))), self.name)
                self._required.append(self._tap.pub)  # the barrier waits until the logger listens
            tap = self._tap
        cc = BLOCK if self.lockstep or block else DROP
        pub = CountingPub(self.node.publisher(self.key(suffix), congestion_control=cc), self.published, tap, suffix)
        if required:
            self._required.append(pub.pub)
        return pub

    def flush_taps(self) -> None:
        if self._tap is not None:
            self._tap.flush()

    def subscribe(self, suffix: str):
        """A lockstep input: read blocking in sim mode (see BlockingSubscription), through the bridge in wall mode.
        Composed, through the bridge in both, called in the thread that has the sample (Node.subscribe)."""
        self._owns(suffix, security.reads(self.name), "read")
        return self.node.subscribe(self.key(suffix), blocking=self.lockstep and not self.composed,
                                   direct=self.composed)

    def _owns(self, suffix: str, allowed: list[str], what: str) -> None:
        """Composed: zenoh's access control sees the process's identity, which may put and read what all its
        services may; each service is held to its own rules here."""
        if self.composed and suffix not in allowed:
            raise security.SecurityError(f"{self.name} may not {what} {suffix!r} (services/graph.py)")

    async def start(self) -> None:
        """Start-up barrier; on the wall clock also a common t = 0, announced by the plant (the pace-maker). An
        observer joins the barrier (so it misses nothing the flight puts) but keeps no clock of the run."""
        self.phases["built"] = wall_seconds()
        starts = None
        if not self.lockstep and not self.observer and self.name != "plant":
            starts = self.node.subscribe(self.key(graph.ctl("plant")))
        await self.node.barrier(self.run, self.name, self.expected, self.args.barrier_timeout,
                                publishers=self._required)
        self.phases["ready"] = wall_seconds()
        if self.lockstep or self.observer:
            placement.pin(self.cpus)
            return
        if self.args.epoch is not None:  # a respawn joins the flight's clock
            self.clock.start(self.args.epoch)
            self._flight_priority()
            return
        if self.name == "plant":
            epoch = epoch_in(START_DELAY_S)
            self.status("start", repr(epoch))
        else:
            epoch = None
            while epoch is None:
                item = await starts.recv_timeout(self.args.barrier_timeout)
                if item is None:
                    raise Stalled("no start time from the plant")
                if item.msg.state == "start":
                    epoch = self._epoch(item)
        self.clock.start(epoch)
        self._flight_priority()
        await self.clock.sleep_until(0.0)

    def _flight_priority(self) -> None:
        if self.aircraft_at_1x:  # the flight loop, not the start-up's work, preempts everything ordinary
            self.priority = _raise_priority(realtime=True)

    def _epoch(self, item) -> float | None:
        try:
            if item.msg.service != "plant":
                raise Rejected("service mismatch", item.msg.service)
            epoch = float(item.msg.message)
            if not math.isfinite(epoch):
                raise ValueError(epoch)
            return epoch
        except (ValueError, Rejected) as exc:
            self.rejections.add(item.key, "bad start", str(exc))
            return None

    def track(self, suffix: str, counts: dict) -> None:
        """Report a core's own refusals (reason -> n, updated in place) under the key they came on."""
        self._tracked.append((self.key(suffix), counts))

    def rejected(self) -> dict:
        out = self.rejections.merge(self.node.rejected)
        for key, counts in self._tracked:
            per = out.setdefault(key, {})
            for reason, n in counts.items():
                per[reason] = per.get(reason, 0) + n
        return {k: v for k, v in out.items() if v}

    def status(self, state: str, message: str = "", t: float = 0.0) -> None:
        """A Status on ctl/<name> (start, serving, ...; `done` says the end-of-run report)."""
        self.node.status(self.run, self.name, state, message, t=t)

    def progress(self, t: float, message: str = "") -> None:
        self.node.status(self.run, self.name, "running", message, t=t, stamp_ns=0, drop=not self.lockstep)

    async def report(self, suffix: str, columns: list[str], rows: np.ndarray) -> None:
        """Send this service's per-tick record to the launcher (a Series message). A session closed right after a
        large put may not have sent it all, so with --ack-reports wait for the launcher's confirmation."""
        self.phases.setdefault("loop_end", wall_seconds())
        self.flush_taps()
        pub = self.publisher(suffix, required=False, block=True)  # the flight is over: order, not deadlines
        t_ns = to_ns(self.clock.now())
        for part in reports.split(self.name, columns, rows, t_ns):
            pub.put(part, t_ns)
        if self._acks is not None and not await self.confirmed():
            logging.getLogger(self.name).warning("the launcher did not confirm the %s report", suffix)

    async def confirmed(self) -> bool:
        """With --ack-reports: wait up to REPORT_ACK_S for the launcher to say it has this service's last report or
        its done status (a session closed right after a put may not have sent it: under load a 1x flight's summary
        lacked the plant's done report). Without: a pause for the put to leave."""
        if self._acks is None:
            await asyncio.sleep(0.1)
            return True
        deadline = wall_seconds() + REPORT_ACK_S
        while (left := deadline - wall_seconds()) > 0:
            item = await self._acks.recv_timeout(left)
            if item is not None and item.msg.state == "received" and item.msg.message == self.name:
                return True
        return False

    def put_faults(self, pub: CountingPub, faults: list) -> None:
        for f in faults:
            logging.getLogger(self.name).warning("fault: %s: %s (t = %.2f s)", f.source, f.what, f.stamp_ns * 1e-9)
            pub.put(f, f.stamp_ns)

    def done(self, extra: dict | None = None) -> None:
        """The done status: what this service published, refused and used; `extra` adds or overrides entries."""
        use = resource.getrusage(resource.RUSAGE_SELF)  # all threads, zenoh's included
        self.phases.setdefault("loop_end", wall_seconds())
        self.flush_taps()
        self.phases["done"] = wall_seconds()
        body = {"published": self.published, "bad": self.node.bad_counts,
                "rejected": self.rejected(),
                "cpu_s": round(use.ru_utime + use.ru_stime, 3), "phases": self.phases, "cpus": placement.current()}
        if not self.lockstep and not self.observer:
            body["deadline_misses"] = self.deadline_misses
        if self.priority:
            body["priority"] = self.priority
        if self._acks is not None:
            self._acks.drain()  # what confirmed() reads next is the launcher's answer to this
        self.status("done", json.dumps({**body, **(extra or {})}), t=self.clock.now())


AIRCRAFT_RT_PRIORITY = 10  # SCHED_FIFO 1..99: above every ordinary task, below the kernel's own (50)


def _raise_priority(realtime: bool) -> str:
    """At 1x the aircraft's deadlines are real: ask the scheduler to run the plant and the onboard before any
    ordinary work (the ground's, the observers', a respawn's imports, other programs). With `realtime` (the flight
    loop) SCHED_FIFO where allowed (root, CAP_SYS_NICE or RLIMIT_RTPRIO); else, and during start-up, nice -10
    (CAP_SYS_NICE); else as is. Returns what it got, for the done report. Linux keeps a policy per thread:
    zenoh's threads, already running, carry the messages the loop waits for, and threads started later inherit
    it. The loop sleeps between ticks, and the kernel's RT throttling (95 % of each second by default) leaves the
    rest of the machine a share even if it did not."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    policies = ((_fifo, f"fifo {AIRCRAFT_RT_PRIORITY}"),) if realtime else ()
    for policy, label in (*policies, (_nice, "nice -10")):
        try:
            for tid in tids:
                try:
                    policy(tid)
                except ProcessLookupError:  # a thread that ended meanwhile
                    pass
            return label
        except OSError:  # not allowed: the next policy
            continue
    return "none"


def _fifo(tid: int) -> None:
    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(AIRCRAFT_RT_PRIORITY))


def _nice(tid: int) -> None:
    os.setpriority(os.PRIO_PROCESS, tid, -10)


class _Watchdog:
    """Lockstep reads block in zenoh (no timeout there): a thread ends the process, naming what it waited for,
    when one wait outlasts STALL_S. The launcher stops a failed run sooner; this covers a service run by hand.
    One wait per reader (the subscription): a composed process has several at once."""

    def __init__(self):
        self.waits: dict[int, tuple[str, float]] = {}
        self._thread: threading.Thread | None = None

    def arm(self, reader, what: str) -> None:
        self.waits[id(reader)] = (what, wall_seconds())
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="lockstep-watchdog", daemon=True)
            self._thread.start()

    def disarm(self, reader) -> None:
        self.waits.pop(id(reader), None)

    def _watch(self) -> None:
        while True:
            time.sleep(1.0)
            for what, since in list(self.waits.values()):
                if wall_seconds() - since > STALL_S:
                    print(f"error: no {what} for {STALL_S:.0f} s: a peer has stopped", file=sys.stderr, flush=True)
                    os._exit(3)


_watchdog = _Watchdog()


async def recv(sub: Subscription, what: str):
    """Next item of a lockstep input; a peer silent for STALL_S is an error that names what was awaited."""
    _watchdog.arm(sub, what)
    try:
        item = await sub.recv_timeout(STALL_S)
    finally:
        _watchdog.disarm(sub)
    if item is None:
        raise Stalled(f"no {what} for {STALL_S:.0f} s: a peer has stopped")
    return item


async def recv_valid(shell: Shell, sub: Subscription, what: str, cls, seq: int | None = None):
    """Next message of a lockstep input that is a valid `cls` (and in lockstep carries `seq`); refused ones are
    counted per key and reason and skipped."""
    while True:
        item = await recv(sub, what)
        try:
            check_message(item.msg, cls)
            if seq is not None and shell.lockstep and item.msg.seq != seq:
                raise Rejected("stale seq" if item.msg.seq < seq else "seq gap", f"{item.msg.seq}, expected {seq}")
            return item
        except Rejected as exc:
            shell.rejections.reject(item.key, exc)


def main_for(name: str, doc: str, body) -> None:
    """Entry point of a flight service: parse its command line, then `run`."""
    run(name, parser(name, doc).parse_args(), body)


class Member(NamedTuple):
    """One service of a process: its name, its parsed command line, its body, and whether it is an observer."""
    name: str
    args: argparse.Namespace
    body: Callable
    observer: bool = False


def run(name: str, args, body, observer: bool = False) -> None:
    """Open the node, run `body(shell)` and end the process: exit with the code `body` returns (0 for None); a bad
    option, address or credential is one line and exit 2, a stalled peer exit 3, a stop 143 (Ctrl-C: 130 for an
    observer, as every command)."""
    _run(name, [Member(name, args, body, observer)], composed=False)


def run_composed(group: str, members: list[Member]) -> None:
    """Several services in this process (docs/mesh.md, "Composed processes"): one node, joined as identity
    `group`, and one event loop with a task per service, as `run` ends a process. A service that fails stops the
    others (a composed process is one failure domain); SIGTERM ends the process at once, unless an observer must
    close its file first (then it cancels every service)."""
    if not any(m.observer for m in members):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _run(group, members, composed=True)


def _run(proc: str, members: list[Member], composed: bool) -> None:
    for m in members:
        m.args.t_main = wall_seconds()  # this service's modules are imported
    logging.basicConfig(level=logging.INFO, format=f"{proc}: %(levelname)s %(message)s")
    observer = all(m.observer for m in members)

    async def one(node, m: Member):
        shell = Shell(m.name, m.args, node, m.observer, composed)
        try:
            return await m.body(shell)
        except Exception as exc:
            node.status(m.args.run, m.name, "error", f"{type(exc).__name__}: {exc}")
            raise

    async def amain():
        async with Node(config_from_args(members[0].args, proc), name=proc) as node:
            if not composed:
                return await one(node, members[0])
            try:
                async with asyncio.TaskGroup() as tg:
                    tasks = [tg.create_task(one(node, m)) for m in members]
            except BaseExceptionGroup as group:  # the first service's error is the process's
                raise group.exceptions[0] from None
            return next((c for c in (t.result() for t in tasks) if c), 0)

    try:
        code = run_service(amain)
    except asyncio.CancelledError:  # SIGTERM: the session is closed; go now
        sys.stderr.flush()
        os._exit(143)
    except KeyboardInterrupt:
        sys.stderr.flush()
        os._exit(130 if observer else 143)
    except (UsageError, SecurityError) as exc:
        print(f"{proc}: error: {exc}", file=sys.stderr)
        raise SystemExit(2)
    except Stalled as exc:
        print(f"{proc}: error: {exc}", file=sys.stderr)
        raise SystemExit(3)
    # The session is closed and every output written: skip the interpreter's teardown (torch's and zenoh's
    # threads take up to a second to wind down, the run's critical path at the end).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code or 0)


__all__ = ["Shell", "Member", "main_for", "run", "run_composed", "add_run_args", "recv", "recv_valid", "wall_seconds", "SERVICES"]
