"""Playing a recorded run back: what the two replays share (onto the mesh, services/logger/replay.py; to Foxglove
clients, services/viewer/replay.py): the file's summary and topics, the replay's time window, and its
records released at their recorded pace. No zenoh, no server.
"""
from __future__ import annotations

import asyncio

from mcap.reader import make_reader

from services.clock import WallClock, to_ns
from services.logger.reader import LogFileError, _corrupt, check_file, iter_records
from services.usage import UsageError

YIELD_EVERY = 256  # --fast: let the event loop breathe this often


def file_summary(path: str):
    """The summary section of a finished MCAP file (None when it has none)."""
    check_file(path)
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary()
        except Exception as exc:
            raise _corrupt(path, exc) from None


def file_topics(path: str) -> list[str]:
    summary = file_summary(path)
    if summary is None:
        raise LogFileError(f"{path}: MCAP file has no summary (channels unknown)")
    return sorted({c.topic for c in summary.channels.values()})


def window(args) -> tuple[int | None, int | None, float | None]:
    """(start_ns, end_ns, rate) of the replay command's --start, --end, --rate and --fast (rate None: back to
    back)."""
    start_ns = None if args.start is None else to_ns(args.start)
    end_ns = None if args.end is None else to_ns(args.end)
    rate = None if args.fast else args.rate
    if rate is not None and not rate > 0:
        raise UsageError(f"--rate: must be > 0, got {args.rate!r}")
    return start_ns, end_ns, rate


async def paced(path: str, topics, start_ns, end_ns, rate):
    """The log's records (topic, log_ns, publish_ns, seq, data), each released at its log time divided by `rate`
    from the first; with `rate` None back to back, letting the event loop run every YIELD_EVERY records."""
    clock = WallClock()
    first = None
    n = 0
    for record in iter_records(path, topics, start_ns, end_ns):
        log_ns = record[1]
        if rate is not None:
            if first is None:
                first = log_ns
                clock.start()
            await clock.sleep_until((log_ns - first) * 1e-9 / rate)
        elif n % YIELD_EVERY == 0:
            await asyncio.sleep(0)
        yield record
        n += 1
