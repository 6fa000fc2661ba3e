"""`python -m services.logger replay FILE --live [HOST:]PORT`: serve a recorded MCAP to Foxglove clients.

Every channel of the file (the run's keys, the derived pose channel and the live view's /view/* channels, which
the logger writes) is advertised with its recorded schema; once a client has subscribed (or --wait has passed),
the messages go out in log-time order with their recorded log times and payload bytes, spaced like the recording
divided by --rate, or back to back with --fast. The same layout then shows the replay and the live run.
"""
from __future__ import annotations

import asyncio
import sys

from services.clock import wall_seconds
from services.logger.playback import file_summary, paced, window
from services.viewer.server import AddressError, LiveServer, parse_address

BACKLOG = 1 << 16  # per client: a replay at --fast should not outrun a client that reads as it comes
WAIT_S = 30.0  # default --wait with --live: time to open Foxglove and connect
SETTLE_S = 0.5  # after the first subscription, for the client's other subscriptions to arrive
LINGER_S = 1.0  # after the last message, before the server closes (queued messages leave)


def file_channels(path: str) -> dict[str, tuple[str, bytes]]:
    """{topic: (schema name, schema bytes)} of a finished MCAP file."""
    summary = file_summary(path)
    out = {}
    for ch in (summary.channels.values() if summary else ()):
        schema = summary.schemas.get(ch.schema_id)
        out[ch.topic] = (schema.name, bytes(schema.data)) if schema else ("", b"{}")
    return out


async def _serve(args, server: LiveServer, topics: list[str]) -> int:
    wait = WAIT_S if args.wait is None else args.wait
    deadline = wall_seconds() + wait
    while not server.subscribed and wall_seconds() < deadline:
        await asyncio.sleep(0.05)
    if server.subscribed:
        await asyncio.sleep(SETTLE_S)
    else:
        print(f"replay: no client subscribed within {wait:g} s; serving anyway", file=sys.stderr)
    start_ns, end_ns, rate = window(args)
    total = 0
    while True:
        async for topic, log_ns, _pub, _seq, data in paced(args.file, topics, start_ns, end_ns, rate):
            server.log(topic, data, log_ns)
            total += 1
        if not args.loop:
            break
    await asyncio.sleep(LINGER_S)
    return total


def serve_file(args, topics: list[str]) -> int:
    """The replay command's --live path; topics: the recorded topics to serve."""
    window(args)  # a bad --rate fails before the server starts
    try:
        host, port = parse_address(args.live)
        channels = file_channels(args.file)
        server = LiveServer(host, port, {t: channels[t] for t in topics}, backlog=BACKLOG)
    except AddressError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"replay: serving {args.file} on ws://{host}:{server.port}", file=sys.stderr, flush=True)
    try:
        total = asyncio.run(_serve(args, server, topics))
    except (KeyboardInterrupt, asyncio.CancelledError):
        return 130
    finally:
        report = server.report()
        server.close()
    print(f"replay: {total} messages read, {sum(report['served'].values())} served to {report['clients']} "
          f"client(s)", file=sys.stderr)
    return 0
