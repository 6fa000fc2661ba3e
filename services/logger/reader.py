"""Reading finished rotorlink MCAP files: raw records in log-time order, or decoded series for analysis.

Every problem with the file (missing, empty, not MCAP, unfinished or cut short, corrupt) is a LogFileError
whose message names the file; an unfinished file's message points to `recover`.
"""
from __future__ import annotations

import os
from typing import Any, Iterable, Iterator

import msgspec
from mcap.reader import make_reader

from services import messages
from services.logger.scan import MAGIC
from services.usage import UsageError


class LogFileError(UsageError):
    """A log file that cannot be read; str() names the file and the problem."""


def recover_hint(path: str | os.PathLike) -> str:
    return f"run `python -m services.logger recover {os.fspath(path)} OUT.mcap` to salvage its complete chunks"


def check_file(path: str | os.PathLike) -> None:
    """Raise LogFileError unless `path` looks like a finished MCAP file (magic at both ends)."""
    p = os.fspath(path)
    try:
        size = os.path.getsize(p)
        with open(p, "rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(size - len(MAGIC), 0))
            tail = f.read(len(MAGIC))
    except OSError as exc:
        raise LogFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise LogFileError(f"{p}: empty file, not an MCAP log")
    if head != MAGIC:
        raise LogFileError(f"{p}: not an MCAP file (bad magic)")
    if tail != MAGIC or size < 2 * len(MAGIC) + 9:
        raise LogFileError(f"{p}: unfinished or cut short (no MCAP footer; writer killed?); {recover_hint(p)}")


def _corrupt(path, exc: Exception) -> LogFileError:
    return LogFileError(f"{os.fspath(path)}: corrupt MCAP file ({type(exc).__name__}: {exc}); {recover_hint(path)}")


def iter_records(
    path: str | os.PathLike,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[str, int, int, int, bytes]]:
    """(topic, log_time_ns, publish_time_ns, sequence, data) in log-time order, log_time in [start_ns, end_ns)."""
    check_file(path)
    topics = None if topics is None else list(topics)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for _schema, channel, msg in reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True):
                yield channel.topic, msg.log_time, msg.publish_time, msg.sequence, msg.data
        except LogFileError:
            raise
        except Exception as exc:
            raise _corrupt(path, exc) from None


def decode_payload(topic: str, data: bytes) -> Any:
    """A rotorlink message struct for known keys, else the plain JSON value (dict) of the payload."""
    kind = messages.kind_for_key(topic)
    if kind is not None:
        return messages.decode(kind, data)
    try:
        return msgspec.json.decode(data)
    except msgspec.DecodeError as exc:
        raise messages.MessageError(f"{topic}: payload is not JSON: {exc}") from None


def load_series(path: str | os.PathLike, topics: Iterable[str] | None = None) -> dict[str, list[Any]]:
    """{topic: [decoded message, ...]} in log-time order. Raises LogFileError, or MessageError on a bad payload."""
    out: dict[str, list[Any]] = {}
    for topic, _log, _pub, _seq, data in iter_records(path, topics):
        out.setdefault(topic, []).append(decode_payload(topic, data))
    return out


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """{name: record} of the file's metadata records (a repeated name keeps the last one)."""
    check_file(path)
    with open(path, "rb") as f:
        try:
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        except Exception as exc:
            raise _corrupt(path, exc) from None
