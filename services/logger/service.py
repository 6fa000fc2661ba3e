"""`python -m services.logger record`: the logger service. Records every message of a run to one MCAP file.

Subscribes to rotorlink/<run>/** (validating decode: bad payloads are counted by the Node and dropped; in sim clock
every key but the tapped ones, whose messages come in Tap batches from their owners: services/mesh/tap.py), then joins
the start-up barrier, so no first message is lost. Each sample is written with log_time = its attachment time,
publish_time = stamp_ns, sequence = seq, payload bytes as received. The live view's channels (/view/*, from
services/viewer/core.py) are written beside them, so the Foxglove layout opens a log like the live server; pose
and commands there at VIEW_HZ.

End of run (drain protocol):
  - every expected service publishes on ctl/<service> Status(state="done",
    message='{"published": {"<full key>": count, ...}, ...}'); state "error" counts as done with nothing announced;
  - once all expected services are done, the logger keeps receiving until its per-key counts reach the announced
    counts (summed over services) or `--drain-timeout` passes (then the short keys are reported);
  - Status(service="launcher", state="stop"), SIGTERM or Ctrl-C: write what has arrived and finish;
  - then it closes the file and publishes Status(service="logger", state="done",
    message='{"recorded": {...}, "bad": n, "short": {key: [got, announced]}, "reason": ..., "file": ...,
    "lost": {key: n}, "complete": bool}').

Losses (wall clock: the mesh drops what a reader that falls behind cannot take, docs/reliability.md): seq gaps on
the keys that count every put, and the aircraft's messages announced after the last one recorded
(services/logger/losses.py). A segment
with losses gets a "segment" metadata record {"complete": "false", "lost": JSON}, and once it has seen a gap the
drain ends when every service is done and nothing new came for QUIET_S (the missing messages will not come).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys

from services import graph
from services import messages
from services.clock import wall_seconds
from services.logger.losses import Gaps
from services.logger.recorder import Recorder, run_metadata
from services.mesh.tap import untap
from services.viewer.core import CHANNELS as VIEW_CHANNELS, ViewCore
from services.rejects import MAX_STAMP_NS, Rejected, Rejections, check_message

IDLE_S = 0.25  # idle wake-up: flush timer and deadline checks
POLL_S = 0.002  # how often the FIFO is looked at
FLUSH_PERIOD_S = 1.0
ME = "logger"
QUIET_S = 0.5  # a lossy segment's drain: every service done and nothing new for this long
SETTLE_S = 1.0  # told to stop: what is still in flight is taken for at most this long
VIEW_HZ = 10.0


def run_record(tree: dict, run: str) -> dict[str, str]:
    """The "run" metadata record of a log: headline options, the run id, the whole options tree as JSON."""
    head = {k: tree.get(k) for k in ("scenario", "controller", "seed", "mode", "clock", "duration", "dt")}
    return run_metadata({**head, "run": run, "options_json": json.dumps(tree, sort_keys=True)})


class Drain:
    """End-of-run bookkeeping: who is done, what they announced, what is still missing.

    A done report is believed only for what its sender owns (graph.published_by) and only up to `max_count`
    messages per key (the run's ticks, twice over for link duplicates): a forged or broken announcement cannot make
    the logger wait for its drain timeout. Refused statuses are counted in `rejected` (key -> reason -> n)."""

    def __init__(self, expected, run: str | None = None, max_count: int | None = None,
                 rejected: Rejections | None = None):
        self.expected = set(expected) - {ME}
        self.done: set[str] = set()
        self.announced: dict[str, int] = {}
        self.stop = False
        self.run = run
        self.max_count = max_count
        self.rejected = rejected if rejected is not None else Rejections(ME)

    def on_status(self, st, key: str | None = None) -> None:
        """One Status from ctl/<service> (`key`, the full key it came on, when known)."""
        where = key or "ctl"
        try:
            check_message(st, messages.Status)
            if key is not None and self.run is not None and key != messages.key(self.run, graph.ctl(st.service)):
                raise Rejected("service mismatch", f"{st.service!r} on {key}")
            if st.service == "launcher" and st.state == "stop":
                self.stop = True
            elif st.service in self.expected and st.state in ("done", "error") and st.service not in self.done:
                announced = self._announced(st) if st.state == "done" else {}
                self.done.add(st.service)
                for k, n in announced.items():
                    self.announced[k] = self.announced.get(k, 0) + n
        except Rejected as exc:
            self.rejected.reject(where, exc)

    def _announced(self, st) -> dict[str, int]:
        from services.mesh.statuses import StatusReader, announced

        try:
            report = StatusReader.object(st.message)
        except Rejected as exc:
            raise Rejected("unreadable done", str(exc)) from None
        return announced(self.run, st.service, report, self.max_count)

    @property
    def all_done(self) -> bool:
        return self.expected <= self.done

    def short(self, counts: dict[str, int]) -> dict[str, list[int]]:
        return {k: [counts.get(k, 0), n] for k, n in sorted(self.announced.items()) if counts.get(k, 0) < n}


async def record(shell) -> int:
    """The logger's body on its shell (services/mesh/shell.py): the node, options, barrier and done report are the
    shell's; the recording, the drain and the losses are the logger's."""
    from services.mesh.statuses import max_announced
    from services.usage import UsageError

    args, tree, opts, node = shell.args, shell.tree, shell.opts, shell.node
    path = os.path.join(args.out, args.file)
    prefix = messages.key(args.run, "")
    ctl = prefix + graph.ctl("")
    counts: dict[str, int] = {}
    drain = Drain(shell.expected, args.run, max_announced(opts), shell.rejections)
    gaps = Gaps(prefix, drain.max_count, drain.rejected)
    reason = "drained"
    try:
        os.makedirs(args.out, exist_ok=True)
        rec = Recorder(path, metadata={"run": run_record(tree, args.run)}, flush_period_s=FLUSH_PERIOD_S)
    except OSError as exc:
        raise UsageError(f"--out {exc.filename or path}: {exc.strerror or exc}") from None
    # The live view's /view/* channels, so one layout opens a log and the live server; the per-tick ones at
    # VIEW_HZ (each costs the logger an MCAP write; the raw keys keep every tick).
    view = ViewCore(opts.path, opts.run_seconds, tick_every=max(1, round(1.0 / (VIEW_HZ * opts.dt))))
    try:
        # Before the barrier: nothing published after it is missed. Taken in batches (see _poll) rather than
        # one thread hand-off per message: the logger receives every message of the run.
        sub = _inputs(node, prefix, lockstep=shell.lockstep)
        write, flush, write_view, feed_view = rec.record, rec.flush_if_due, rec.record_extra, view.feed
        skip = len(prefix)
        taps = {prefix + k for k in graph.TAP_KEYS}

        def consume(items) -> None:
            for item in items:
                if item.key in taps:
                    consume(untap(item, prefix, drain.rejected))
                    continue
                key, msg = item.key, item.msg
                if not (0 <= item.t_ns <= MAX_STAMP_NS and 0 <= msg.stamp_ns <= MAX_STAMP_NS):
                    drain.rejected.add(key, "bad stamp", f"{item.t_ns} / {msg.stamp_ns}")  # MCAP times are u64
                    continue
                write(key, item.raw, item.t_ns, msg.stamp_ns, msg.seq)
                counts[key] = counts.get(key, 0) + 1
                gaps.see(key, msg.seq)
                for topic, data in feed_view(key[skip:], msg, item.t_ns):
                    write_view(topic, VIEW_CHANNELS[topic], data, item.t_ns)
                if key.startswith(ctl):
                    drain.on_status(msg, key)

        try:
            await shell.start()
            deadline = None
            last_item = wall_seconds()
            while True:
                items = await _poll(sub, IDLE_S)
                consume(items)
                if items:
                    last_item = wall_seconds()
                flush(wall_seconds())
                # Drained first: a logger behind a flood may take every done and the launcher's stop in one batch.
                if drain.all_done and not drain.short(counts):
                    break
                if drain.stop:
                    await _settle(sub, consume)
                    reason = "stopped by launcher"
                    break
                if drain.all_done:
                    now = wall_seconds()
                    if gaps.any and now - last_item >= QUIET_S:
                        reason = "drained, with losses"
                        break
                    deadline = deadline or now + args.drain_timeout
                    if now >= deadline:
                        reason = "drain timeout"
                        break
        except asyncio.CancelledError:
            consume(sub.drain())
            reason = "cancelled (SIGTERM/Ctrl-C)"
        finally:
            missing = gaps.missing(drain.announced)
            if missing:
                _mark_incomplete(rec, missing)
            rec.close()
        short = drain.short(counts)
        bad = sum(node.bad_counts.values())
        if rec.error:  # the flight went on; what was written before stays recoverable
            reason = f"{reason}; recording stopped at t = {rec.stopped_at_ns * 1e-9:.2f} s: {rec.error}"
        if short:
            print(f"logger: {reason}; short keys [received, announced]: {short}", file=sys.stderr)
        if missing:
            print(f"logger: {path} is incomplete: lost {sum(missing.values())} messages: {missing}",
                  file=sys.stderr)
        if bad:
            print(f"logger: dropped {bad} invalid payloads: {node.bad_counts}", file=sys.stderr)
        print(f"logger: wrote {path}: {sum(counts.values())} messages ({reason})", file=sys.stderr)
        if reason.startswith("cancelled"):
            return 143
        shell.done({"recorded": counts, "bad": bad, "short": short, "reason": reason, "file": path,
                    "stopped": rec.error and {"why": rec.error, "t": rec.stopped_at_ns * 1e-9},
                    "lost": missing, "complete": not missing})
        await shell.confirmed()
        return 0
    finally:
        rec.close()


def _mark_incomplete(rec, missing: dict[str, int]) -> None:
    """The segment says itself that it is incomplete, and what it lacks (read with `logger info`)."""
    try:
        rec.add_metadata("segment", {"complete": "false", "lost": json.dumps(missing, sort_keys=True)})
    except Exception as exc:  # a file that cannot take it (closed, disk full) must not hide the recording
        print(f"logger: could not mark {rec.path} incomplete: {exc}", file=sys.stderr)


def _inputs(node, prefix: str, lockstep: bool):
    """Everything of the run; in sim clock every key but the tapped ones, whose messages come in Tap batches. Read
    from zenoh's FIFO in batches (see _poll), or from one queue in arrival order for several keys."""
    if not lockstep:
        return node.subscribe(prefix + "**", blocking=True)
    keys = [k for k in graph.TOPICS if k not in graph.TAPPED] + [graph.ctl("*")]
    return node.subscribe_many([prefix + k for k in keys])


async def _poll(sub, timeout: float) -> list:
    """What has arrived, waiting up to `timeout` for something: the FIFO is looked at every POLL_S, so under
    load each look takes a batch."""
    waited = 0.0
    while True:
        items = sub.drain()
        if items or waited >= timeout:
            return items
        await asyncio.sleep(POLL_S)
        waited += POLL_S


async def _settle(sub, consume, quiet_s: float = 0.2, limit_s: float = SETTLE_S) -> None:
    """Take whatever is still in flight: stop once nothing arrived for `quiet_s`, or after `limit_s` (a mesh
    flooded by an outsider is never quiet)."""
    end = wall_seconds() + limit_s
    while wall_seconds() < end:
        items = await _poll(sub, quiet_s)
        if not items:
            return
        consume(items)


def _cmd_record(args) -> int:
    from services.mesh.shell import run

    run(ME, args, record, observer=True)  # ends the process with the body's code (services/mesh/shell.py)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from services.mesh.shell import add_run_args

    p = sub.add_parser("record", help="logger service: record every message of a run on the mesh to MCAP")
    add_run_args(p, expect=",".join(n for n in graph.SERVICES if n != ME))  # --run, --options, --out, --expect, ...
    p.add_argument("--file", default="run.mcap", help="file name inside --out (default run.mcap)")
    p.add_argument("--drain-timeout", type=float, default=10.0,
                   help="after every service is done, wait at most this long for announced messages, s")
    p.add_argument("--cpus", default=None, metavar="N+M",
                   help="run on these CPUs once the run has started (the launcher's placement)")
    p.add_argument("--ack-reports", action="store_true",
                   help="at the end, wait (up to 3 s) for the launcher to confirm the done report")
    p.set_defaults(func=_cmd_record)
