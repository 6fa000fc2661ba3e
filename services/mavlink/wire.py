"""MAVLink 2 bytes in and out, without I/O: pymavlink's codec writing to a buffer, signing, and every refusal
counted by reason.

Both ends (the vehicle's gateway and the ground side) read through `Wire.parse`: a message that is not a valid,
well-signed MAVLink 2 message of a known type is never handed on; it is counted under one of REASONS.
"""
from __future__ import annotations

import hashlib
import os
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's dialect choice: MAVLink 2 before its first import

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

SIGNING_EPOCH = 1420070400  # MAVLink signing timestamps count 10 us from 2015-01-01 (Unix s)
KEY_BYTES = 32
REASONS = ("bad crc", "bad length", "bad signature", "unsigned", "unknown message", "malformed")


class _MAVLink(mavlink.MAVLink):
    def check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
        """pymavlink 2.4.50 records a stream's timestamp before it checks the signature: one forged message with a
        later timestamp would turn every genuine one after it into a refused replay. The signature first."""
        h = hashlib.sha256(self.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)


class Outbox:
    """The file pymavlink's codec writes to: what is sent, kept until the shell takes it."""

    def __init__(self):
        self.chunks: list[bytes] = []

    def write(self, data) -> None:
        self.chunks.append(bytes(data))

    def take(self) -> list[bytes]:
        out, self.chunks = self.chunks, []
        return out


def signing_timestamp(unix_s: float) -> int:
    return int(max(0.0, unix_s - SIGNING_EPOCH) * 100_000)


class Wire:
    """One MAVLink 2 link's codec. `key`: the 32-byte signing key (None = unsigned): outgoing messages are signed
    and incoming ones must carry a valid signature, unsigned ones are refused (as ArduPilot does once signing is
    set up). `rejected`: reason -> count."""

    def __init__(self, system: int, component: int, key: bytes | None, unix_s: float | None = None):
        self.outbox = Outbox()
        self.mav = _MAVLink(self.outbox, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True  # a bad message becomes MAVLink_bad_data, not an exception
        self.signed = key is not None
        if key is not None:
            if len(key) != KEY_BYTES:
                raise ValueError(f"a MAVLink signing key has {KEY_BYTES} bytes, got {len(key)}")
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = bytes(key), True, 0
            s.allow_unsigned_callback = lambda _mav, _msg_id: False
            s.timestamp = signing_timestamp(time.time() if unix_s is None else unix_s)
        self.rejected: dict[str, int] = {}
        self.received = 0  # valid messages handed on

    def send(self, msg) -> None:
        self.mav.send(msg)

    def take(self) -> list[bytes]:
        """The bytes of every message sent since the last call (one chunk per message)."""
        return self.outbox.take()

    def parse(self, data: bytes, whole: bool = False) -> list:
        """The valid messages in `data` (any chunk of the byte stream; `whole`: a datagram, whose leftover is
        a broken message, not the start of the next); everything else is counted."""
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # the codec's own failure on hostile bytes: drop what it holds, count it
            msgs = None
        if msgs is None or (whole and self.mav.buf_len() > 0):
            self.mav.buf, self.mav.buf_index = bytearray(), 0
            self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self._refuse("malformed" if msgs is None else "bad length")
            msgs = msgs or []
        out = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._refuse(_reason(m.reason))
            elif isinstance(m, mavlink.MAVLink_unknown):
                self._refuse("unknown message")
            else:
                out.append(m)
        self.received += len(out)
        return out

    def _refuse(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def refuse(self, reason: str) -> None:
        """A message that decoded but cannot be taken (a NaN target, a foreign system): counted by the caller."""
        self._refuse(reason)


def _reason(text: str) -> str:
    text = str(text).lower()
    if "crc" in text:
        return "bad crc"
    if "length" in text or "unpack" in text:
        return "bad length"
    if "signature" in text:
        return "unsigned"  # refined by the caller's signing counters, see Wire.signature_counts
    return "malformed"


def signature_counts(wire: Wire) -> dict[str, int]:
    """Refusals with the signing split: a signature that did not verify against one that was missing."""
    out = dict(wire.rejected)
    sig = wire.mav.signing
    refused = out.pop("unsigned", 0)
    bad = min(sig.badsig_count, refused)
    if bad:
        out["bad signature"] = bad
    if refused - bad:
        out["unsigned"] = refused - bad
    return out


def new_key() -> bytes:
    return os.urandom(KEY_BYTES)
