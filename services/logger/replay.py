"""`python -m services.logger replay FILE`: republish a recorded run onto the mesh.

Messages go out in recorded log-time order, payload bytes unchanged, attachment = the recorded log_time, spaced
by the recorded log-time differences divided by --rate (or back to back with --fast). Derived channels
(`.../foxglove`, `/view/*`) are skipped unless named in --topics. With --live the file is served to Foxglove
clients instead (services/viewer/replay.py). --prefix P replaces the leading `rotorlink/<run>` of every
topic, so a replay can run next to a live run without cross-talk.
"""
from __future__ import annotations

import argparse
import asyncio
import sys

from services.logger.playback import file_topics, paced, window
from services.logger.reader import LogFileError, check_file
from services.logger.recorder import DERIVED_SUFFIX
from services.usage import finite
from services.viewer.core import PREFIX as VIEW_PREFIX


def select_topics(topics: list[str], wanted: list[str] | None) -> list[str]:
    """Recorded topics to replay. `wanted` entries match a full topic or its tail after rotorlink/<run>/."""
    if not wanted:
        return [t for t in topics if not t.endswith(DERIVED_SUFFIX) and not t.startswith(VIEW_PREFIX)]
    out = [t for t in topics if any(t == w or t.endswith("/" + w.strip("/")) for w in wanted)]
    missing = [w for w in wanted if not any(t == w or t.endswith("/" + w.strip("/")) for t in topics)]
    if missing:
        raise LogFileError(f"topics not in the file: {', '.join(missing)} (it has {', '.join(topics)})")
    return out


def retopic(topic: str, prefix: str | None) -> str:
    if not prefix:
        return topic
    parts = topic.split("/", 2)
    if len(parts) < 3 or parts[0] != "rotorlink":
        return prefix.rstrip("/") + "/" + topic
    return prefix.rstrip("/") + "/" + parts[2]


async def replay(args) -> int:
    from services.mesh import Node, config_from_args

    topics = select_topics(file_topics(args.file), args.topics)
    start_ns, end_ns, rate = window(args)
    async with Node(config_from_args(args), name="replay") as node:
        pubs = {t: node.publisher(retopic(t, args.prefix)) for t in topics}
        try:
            await node.wait_matching(list(pubs.values()), 3.0 if args.wait is None else args.wait)
        except TimeoutError as exc:
            print(f"replay: {exc}; replaying anyway", file=sys.stderr)
        total = 0
        while True:
            total += await _one_pass(args.file, topics, pubs, start_ns, end_ns, rate)
            if not args.loop:
                break
        await asyncio.sleep(0.2)  # let the last puts leave before the session closes
    print(f"replay: sent {total} messages from {args.file}", file=sys.stderr)
    return 0


async def _one_pass(path, topics, pubs, start_ns, end_ns, rate) -> int:
    n = 0
    async for topic, log_ns, _pub, _seq, data in paced(path, topics, start_ns, end_ns, rate):
        pubs[topic].put_raw(data, log_ns)
        n += 1
    return n


def _cmd_replay(args) -> int:
    from services.mesh import run_service

    for option in ("start", "end", "rate"):
        finite(getattr(args, option), f"--{option}")
    window(args)  # a bad --rate fails before any zenoh session opens
    check_file(args.file)  # a bad file fails before any zenoh session opens
    if args.live is not None:
        from services.viewer.replay import serve_file

        topics = file_topics(args.file)
        return serve_file(args, select_topics(topics, args.topics) if args.topics else topics)
    try:
        return run_service(lambda: replay(args))
    except (KeyboardInterrupt, asyncio.CancelledError):
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    from services.mesh.zconfig import add_zenoh_args

    p = sub.add_parser("replay", help="republish a recorded run onto the mesh with its recorded timing")
    p.add_argument("file")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast), default 1")
    speed.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--topics", nargs="+", metavar="T", help="only these topics (full, or e.g. heli/pose)")
    p.add_argument("--start", type=float, help="from this log time, run seconds")
    p.add_argument("--end", type=float, help="up to this log time, run seconds (exclusive)")
    p.add_argument("--loop", action="store_true", help="repeat until interrupted")
    p.add_argument("--prefix", help="replace the leading rotorlink/<run> of each topic by this")
    p.add_argument("--wait", type=float, help="wait this long for subscribers to match, s (default 3; with --live "
                                             "30, for a Foxglove client to subscribe)")
    p.add_argument("--live", metavar="[HOST:]PORT",
                   help="serve the file to Foxglove clients (WebSocket) here instead of the mesh (docs/live-view.md)")
    add_zenoh_args(p)
    p.set_defaults(func=_cmd_replay)
