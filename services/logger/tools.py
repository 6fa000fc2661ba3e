"""Log tools behind `python -m services.logger`: `info` and `recover` (the lead adds `replay`).

Each command is a function `(args) -> exit code` registered by `register(subparsers)`. Problems with the
input file raise LogFileError; __main__ turns it into one line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from services.logger.reader import LogFileError, check_file, recover_hint
from services.logger.scan import LinearScan


def _secs(ns: int) -> str:
    return f"{ns / 1e9:.3f} s"


# --- info ------------------------------------------------------------------------------------------------------
def info(path: str, out=sys.stdout) -> None:
    """Print channels (topic, schema, count), log-time range in run seconds and metadata of a finished file."""
    try:
        check_file(path)
    except LogFileError:
        scan = LinearScan(path)
        n = sum(isinstance(r, Message) for r in scan)
        if scan.good_end <= 8:  # not MCAP at all, or empty: plain error
            raise
        raise LogFileError(f"{path}: unfinished or cut short ({scan.problem}); {scan.chunks} complete chunks "
                           f"with {n} messages are readable, {scan.lost_bytes} trailing bytes are not; "
                           f"{recover_hint(path)}") from None
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = list(reader.iter_metadata())
        except Exception as exc:
            raise LogFileError(f"{path}: corrupt MCAP file ({type(exc).__name__}: {exc}); {recover_hint(path)}")
    if summary is None or summary.statistics is None:
        raise LogFileError(f"{path}: MCAP file has no summary/statistics; {recover_hint(path)}")
    st = summary.statistics
    print(f"file: {path} ({os.path.getsize(path)} bytes, {st.chunk_count} chunks)", file=out)
    if st.message_count:
        print(f"log time: {_secs(st.message_start_time)} .. {_secs(st.message_end_time)} "
              f"(duration {_secs(st.message_end_time - st.message_start_time)}), {st.message_count} messages",
              file=out)
    else:
        print("log time: no messages", file=out)
    print("channels:", file=out)
    width = max((len(c.topic) for c in summary.channels.values()), default=5)
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        name = schema.name if schema else "(none)"
        print(f"  {ch.topic:<{width}}  {name:<22} {st.channel_message_counts.get(cid, 0):>9}", file=out)
    print("metadata:", file=out)
    for m in metadata:
        print(f"  [{m.name}]", file=out)
        for k, v in sorted(m.metadata.items()):
            print(f"    {k} = {v}", file=out)


# --- recover ---------------------------------------------------------------------------------------------------
def recover(src: str, dst: str, out=sys.stdout) -> dict:
    """Copy every complete chunk's messages (with schemas, channels, metadata, attachments) of `src` into a
    new finished file `dst`. Returns the report {counts, last_log_time_ns, chunks, lost_bytes, problem,
    finished}; also printed to `out`."""
    if os.path.abspath(src) == os.path.abspath(dst):
        raise LogFileError(f"{src}: recover needs a different output file")
    scan = LinearScan(src)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    counts: Counter[str] = Counter()
    last_log = None
    orphans = 0
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="rotorlink recover")
        for rec in scan:
            if isinstance(rec, Message):
                cid = channel_ids.get(rec.channel_id)
                if cid is None:
                    orphans += 1
                    continue
                w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                counts[topics[rec.channel_id]] += 1
                last_log = rec.log_time if last_log is None else max(last_log, rec.log_time)
            elif isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
                topics[rec.id] = rec.topic
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        w.finish()
    if scan.good_end <= 8:
        os.unlink(dst)
        raise LogFileError(f"{src}: {scan.problem}; nothing to recover")
    report = {"counts": dict(counts), "last_log_time_ns": last_log, "chunks": scan.chunks,
              "lost_bytes": scan.lost_bytes, "problem": scan.problem, "finished": scan.finished,
              "orphan_messages": orphans}
    _print_report(src, dst, report, out)
    return report


def _print_report(src: str, dst: str, r: dict, out) -> None:
    state = "finished file (nothing lost)" if r["finished"] else f"unfinished file: {r['problem']}"
    print(f"{src}: {state}", file=out)
    total = sum(r["counts"].values())
    last = "-" if r["last_log_time_ns"] is None else _secs(r["last_log_time_ns"])
    print(f"recovered into {dst}: {total} messages from {r['chunks']} chunks, last log time {last}", file=out)
    for topic, n in sorted(r["counts"].items()):
        print(f"  {topic}  {n}", file=out)
    if not r["finished"]:
        print(f"lost: {r['lost_bytes']} trailing bytes (a partial chunk or record, discarded), plus whatever the "
              "writer still held in memory (at most one flush period, normally 1 s)", file=out)
    if r["orphan_messages"]:
        print(f"skipped {r['orphan_messages']} messages whose channel record was missing", file=out)


# --- CLI registration ------------------------------------------------------------------------------------------
def _cmd_info(args) -> int:
    info(args.file)
    return 0


def _cmd_recover(args) -> int:
    recover(args.input, args.output)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="channels, counts, time range and metadata of a log")
    p.add_argument("file")
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("recover", help="salvage the complete chunks of an unfinished log into a new file")
    p.add_argument("input")
    p.add_argument("output")
    p.set_defaults(func=_cmd_recover)
