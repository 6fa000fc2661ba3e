"""Linear, crash-tolerant scan of an MCAP file (what `recover` and `info` use on unfinished files).

mcap's seeking reader needs the footer; a file whose writer was killed has none and may end mid-record
(a cut inside a chunk raises struct.error, not EndOfFile). This scanner frames records itself from their
length prefixes, yields the data-section records of every complete chunk, and stops at the first problem,
recording where and why instead of raising.
"""
from __future__ import annotations

import io
import os
from typing import Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
_READERS = {
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.METADATA: Metadata.read,
    Opcode.ATTACHMENT: Attachment.read,
}


class LinearScan:
    """Iterate to get Schema, Channel, Message, Metadata and Attachment records in file order. Afterwards:
    `finished` (DataEnd reached), `good_end` (offset after the last complete record), `size`, `chunks`,
    `problem` (None, or why the scan stopped early)."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        self.size = os.path.getsize(self.path)
        self.finished = False
        self.good_end = 0
        self.chunks = 0
        self.problem: str | None = None

    @property
    def lost_bytes(self) -> int:
        return 0 if self.finished else self.size - self.good_end

    def __iter__(self) -> Iterator[McapRecord]:
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                self.problem = "empty file" if self.size == 0 else "not an MCAP file (bad magic)"
                return
            self.good_end = len(MAGIC)
            while True:
                head = f.read(9)
                if not head:
                    self.problem = "file ends without a footer (writer did not finish)"
                    return
                if len(head) < 9:
                    self.problem = f"partial record header at offset {self.good_end}"
                    return
                opcode, length = head[0], int.from_bytes(head[1:], "little")
                if length > self.size - self.good_end - 9:
                    self.problem = (f"record (opcode 0x{opcode:02x}) at offset {self.good_end} is cut short: "
                                    f"{length} bytes declared, {self.size - self.good_end - 9} present")
                    return
                body = f.read(length)
                try:
                    records = self._parse(opcode, body)
                except Exception as exc:  # anything: struct.error, zstd errors, CRC mismatch, bad UTF-8...
                    self.problem = f"unreadable record (opcode 0x{opcode:02x}) at offset {self.good_end}: {exc!r}"
                    return
                self.good_end += 9 + length
                yield from records
                if opcode == Opcode.DATA_END:
                    self.finished = True
                    return

    def _parse(self, opcode: int, body: bytes) -> list[McapRecord]:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.MESSAGE:
            return [Message.read(stream, len(body))]
        reader = _READERS.get(opcode)
        if reader is None:  # header, indexes, data end, statistics...: nothing to copy
            return []
        record = reader(stream)
        if isinstance(record, Chunk):
            records = breakup_chunk(record, validate_crc=True)
            self.chunks += 1
            return records
        return [record]
