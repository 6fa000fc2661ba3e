"""Pure MCAP recorder core: one channel per key expression, payload bytes written exactly as received.

No zenoh here: the subscriber shell calls `record()` for every sample and `flush_if_due()` with the wall time.
Layout: message encoding `json`, schema encoding `jsonschema`, one schema record per message kind (shared by the
channels of that kind), zstd chunks. `heli/pose` keys also get a derived `<key>/foxglove` channel
(`foxglove.PoseInFrame`, see foxglove.py). Keys with no known kind get a permissive schema instead of being lost.
A write that fails (a full disk) stops the recording, never the caller: `error` says why, `stopped_at_ns` when;
what was written before stays readable with `python -m services.logger recover`.
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

from mcap.writer import CompressionType, Writer

from services import messages
from services.logger import foxglove
from services.outputs import describe

FLUSH_PERIOD_S = 1.0
UNKNOWN_SCHEMA_NAME = "rotorlink.unknown"
DERIVED_SUFFIX = "/foxglove"


def _schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":"), sort_keys=True).encode()


class Recorder:
    """Writes one MCAP file. Not thread-safe: call from one thread (the shell's writer loop). Never raises OSError."""

    _closed = False  # finished, or stopped by a failed write
    _last_ns = 0  # the latest log time given (a failed flush loses what came since the last one)

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, dict[str, str]] | None = None,
        chunk_size: int = 1 << 20,
        compression: CompressionType = CompressionType.ZSTD,
        flush_period_s: float = FLUSH_PERIOD_S,
    ):
        self.path = Path(path)
        self.error: str | None = None  # why the recording stopped early (a write failed)
        self.stopped_at_ns: int | None = None  # the latest log time given when a write failed
        self._file = None
        self._schemas: dict[str | None, int] = {}  # kind (None = unknown) -> schema id
        self._channels: dict[str, tuple[int, int]] = {}  # key -> (channel id, derived channel id or 0)
        self._extra: dict[str, int] = {}  # topic -> channel id (record_extra)
        self.counts: dict[str, int] = {}  # topic -> messages written (derived channels included)
        self.derive_errors = 0  # pose payloads that could not be turned into a PoseInFrame
        self._flush_period = flush_period_s
        self._last_flush: float | None = None
        try:
            self._file = open(self.path, "wb")
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression)
            self._writer.start(profile="", library="rotorlink")
            for name, data in (metadata or {}).items():
                self.add_metadata(name, data)
            self._writer.flush()  # header and metadata reach the file at once
        except OSError as exc:
            self._stop(exc, 0)

    def _stop(self, exc: OSError, log_time_ns: int) -> None:
        """A write failed: keep what is on disk, write nothing more."""
        self.error = describe(exc)
        self.stopped_at_ns = log_time_ns
        self._closed = True
        if self._file is not None:
            try:
                self._file.close()
            except OSError:  # its buffer could not be written either
                pass

    # --- hot path -------------------------------------------------------------------------------------------
    def record(self, key: str, data: bytes, log_time_ns: int, publish_time_ns: int, sequence: int) -> None:
        if self._closed:
            return
        if log_time_ns > self._last_ns:  # statuses come stamped 0
            self._last_ns = log_time_ns
        try:
            self._record(key, data, log_time_ns, publish_time_ns, sequence)
        except OSError as exc:
            self._stop(exc, self._last_ns)

    def _record(self, key: str, data: bytes, log_time_ns: int, publish_time_ns: int, sequence: int) -> None:
        ids = self._channels.get(key)
        if ids is None:
            ids = self._register(key)
        channel_id, derived_id = ids
        sequence &= 0xFFFFFFFF  # MCAP sequence is u32
        self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
        self.counts[key] += 1
        if derived_id:
            try:
                derived = foxglove.pose_in_frame(data)
            except ValueError:
                self.derive_errors += 1
                return
            self._writer.add_message(derived_id, log_time_ns, derived, publish_time_ns, sequence)
            self.counts[key + DERIVED_SUFFIX] += 1

    def record_extra(self, topic: str, schema: dict, data: bytes, log_time_ns: int) -> None:
        """A message of a channel not on the mesh (the live view's /view/* channels); `schema["title"]` names the
        schema. Registered on first use; publish_time = log_time, no sequence."""
        if self._closed:
            return
        try:
            self._record_extra(topic, schema, data, log_time_ns)
        except OSError as exc:
            self._stop(exc, log_time_ns)

    def _record_extra(self, topic: str, schema: dict, data: bytes, log_time_ns: int) -> None:
        cid = self._extra.get(topic)
        if cid is None:
            name = schema["title"]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(name, "jsonschema", _schema_bytes(schema))
            cid = self._extra[topic] = self._writer.register_channel(topic, "json", sid, {"kind": "view"})
            self.counts[topic] = 0
        self._writer.add_message(cid, log_time_ns, data, log_time_ns, 0)
        self.counts[topic] += 1

    def flush_if_due(self, wall_now: float) -> bool:
        """Close the open chunk and flush the file when `flush_period_s` of wall time has passed since the
        last flush (the first call only starts the period). Bounds what a kill -9 loses, so call it after
        every record() and also on a timer while idle. True if flushed."""
        if self._last_flush is None:
            self._last_flush = wall_now
            return False
        if wall_now - self._last_flush < self._flush_period or self._closed:
            return False
        self._last_flush = wall_now
        try:
            self._writer.flush()
        except OSError as exc:
            self._stop(exc, self._last_ns)
            return False
        return True

    # --- registration, metadata, end -----------------------------------------------------------------------
    def _schema_id(self, kind: str | None) -> int:
        sid = self._schemas.get(kind)
        if sid is None:
            if kind is None:
                name, schema = UNKNOWN_SCHEMA_NAME, {"title": UNKNOWN_SCHEMA_NAME}  # accepts any JSON
            elif kind == foxglove.SCHEMA_NAME:
                name, schema = kind, foxglove.POSE_IN_FRAME_SCHEMA
            else:
                schema = messages.json_schema(kind)
                name = schema["title"]
            sid = self._writer.register_schema(name, "jsonschema", _schema_bytes(schema))
            self._schemas[kind] = sid
        return sid

    def _register(self, key: str) -> tuple[int, int]:
        kind = messages.kind_for_key(key)
        meta = {"kind": kind or ""}
        channel_id = self._writer.register_channel(key, "json", self._schema_id(kind), meta)
        self.counts[key] = 0
        derived_id = 0
        if kind == "pose" and key.endswith("/heli/pose"):
            topic = key + DERIVED_SUFFIX
            derived_id = self._writer.register_channel(
                topic, "json", self._schema_id(foxglove.SCHEMA_NAME), {"derived_from": key})
            self.counts[topic] = 0
        self._channels[key] = (channel_id, derived_id)
        return channel_id, derived_id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """One MCAP metadata record (values are stringified; MCAP metadata is str -> str)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.close()
        except OSError as exc:
            self._closed = False
            self._stop(exc, self._last_ns)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5)
    except Exception:
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def run_metadata(options: dict) -> dict[str, str]:
    """The "run" metadata record: every option stringified (dicts/lists as sorted JSON), plus `version` (the
    installed rotorlink package), `git_revision` and `git_dirty` when git is available. Never raises."""
    out: dict[str, str] = {}
    for k, v in options.items():
        if isinstance(v, str):
            out[str(k)] = v
        else:
            try:
                out[str(k)] = json.dumps(v, sort_keys=True, default=str)
            except Exception:
                out[str(k)] = repr(v)
    try:
        from importlib.metadata import version
        out.setdefault("version", version("rotorlink"))
    except Exception:
        out.setdefault("version", "unknown")
    rev = _git("rev-parse", "HEAD")
    out.setdefault("git_revision", rev or "unknown")
    if rev:
        status = _git("status", "--porcelain", "--untracked-files=no")
        if status is not None:
            out.setdefault("git_dirty", "true" if status else "false")
    return out
