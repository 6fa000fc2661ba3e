"""Column reads of selected channels of a finished MCAP file, much faster than mcap's reader.

mcap's reader turns every record of every chunk into Python objects (~60 k msg/s). The analysis needs a few
channels, mostly only log_time and sequence. So: read the summary (chunk indexes), and per chunk read the wanted
channels' MessageIndex records (log_time, offset) with numpy, decompress the chunk once, and gather sequence and
publish_time vectorised; payload bytes are sliced only for channels that ask for them.
Any file without chunk/message indexes falls back to the reader module (slow but general).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from mcap.reader import make_reader

from services.logger.reader import LogFileError, _corrupt, check_file, iter_records

_IDX = np.dtype([("t", "<u8"), ("o", "<u8")])


@dataclass
class Columns:
    """One channel's messages in log-time order."""

    log_ns: np.ndarray  # int64
    publish_ns: np.ndarray  # int64
    seq: np.ndarray  # int64 (MCAP sequence, u32)
    data: list[bytes] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.log_ns)


def _empty(with_data: bool) -> Columns:
    z = np.zeros(0, np.int64)
    return Columns(z, z.copy(), z.copy(), [] if with_data else None)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def read_columns(path: str | os.PathLike, topics: dict[str, bool]) -> dict[str, Columns]:
    """{topic: Columns} for every topic in `topics` (True = also return payload bytes); missing topics are empty."""
    check_file(path)
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or not summary.chunk_indexes:
                return _slow(path, topics)
            ids = {c.id: c.topic for c in summary.channels.values() if c.topic in topics}
            parts: dict[str, list] = {t: [] for t in topics}
            for ci in summary.chunk_indexes:
                if not ci.message_index_offsets:
                    return _slow(path, topics)
                wanted = [cid for cid in ci.message_index_offsets if cid in ids]
                if not wanted:
                    continue
                f.seek(ci.chunk_start_offset)
                raw = f.read(ci.chunk_length + ci.message_index_length)
                buf = _chunk_records(raw, ci)
                arr = np.frombuffer(buf, np.uint8)
                for cid in wanted:
                    idx = _message_index(raw, ci.message_index_offsets[cid] - ci.chunk_start_offset)
                    parts[ids[cid]].append(_gather(buf, arr, idx, topics[ids[cid]]))
    except LogFileError:
        raise
    except Exception as exc:
        raise _corrupt(path, exc) from None
    return {t: _concat(p, topics[t]) for t, p in parts.items()}


def _chunk_records(raw: bytes, ci) -> bytes:
    # Chunk record: opcode u8, length u64, start u64, end u64, usize u64, crc u32, compression str, records (u64 len).
    pos = 9 + 8 + 8 + 8 + 4
    clen = int.from_bytes(raw[pos:pos + 4], "little")
    compression = raw[pos + 4:pos + 4 + clen].decode()
    pos += 4 + clen
    rlen = int.from_bytes(raw[pos:pos + 8], "little")
    return _decompress(compression, raw[pos + 8:pos + 8 + rlen], ci.uncompressed_size)


def _message_index(raw: bytes, at: int) -> np.ndarray:
    # MessageIndex record: opcode u8, length u64, channel u16, records_length u32, (timestamp u64, offset u64)*.
    n = int.from_bytes(raw[at + 11:at + 15], "little")
    return np.frombuffer(raw, _IDX, count=n // 16, offset=at + 15)


def _gather(buf: bytes, arr: np.ndarray, idx: np.ndarray, with_data: bool):
    # Message record: opcode u8, length u64, channel u16, sequence u32, log_time u64, publish_time u64, data.
    off = idx["o"].astype(np.int64)
    seq = _u(arr, off + 11, 4).astype(np.int64)
    pub = _u(arr, off + 23, 8).astype(np.int64)
    log = idx["t"].astype(np.int64)
    data = None
    if with_data:
        length = _u(arr, off + 1, 8).astype(np.int64)
        data = [buf[s:e] for s, e in zip((off + 31).tolist(), (off + 9 + length).tolist())]
    return log, pub, seq, data


def _u(arr: np.ndarray, start: np.ndarray, width: int) -> np.ndarray:
    """Little-endian unsigned ints of `width` bytes at each start offset."""
    b = arr[start[:, None] + np.arange(width)]
    return b.copy().view(np.uint32 if width == 4 else np.uint64).ravel()


def _concat(parts: list, with_data: bool) -> Columns:
    if not parts:
        return _empty(with_data)
    log = np.concatenate([p[0] for p in parts])
    pub = np.concatenate([p[1] for p in parts])
    seq = np.concatenate([p[2] for p in parts])
    order = np.argsort(log, kind="stable")
    data = None
    if with_data:
        flat = [d for p in parts for d in p[3]]
        data = [flat[i] for i in order.tolist()]
    return Columns(log[order], pub[order], seq[order], data)


def _slow(path, topics: dict[str, bool]) -> dict[str, Columns]:
    rows: dict[str, list] = {t: [] for t in topics}
    for topic, log, pub, seq, data in iter_records(path, list(topics)):
        rows[topic].append((log, pub, seq, data))
    out = {}
    for t, r in rows.items():
        if not r:
            out[t] = _empty(topics[t])
            continue
        a = np.array([x[:3] for x in r], dtype=np.int64)
        out[t] = Columns(a[:, 0], a[:, 1], a[:, 2], [x[3] for x in r] if topics[t] else None)
    return out
