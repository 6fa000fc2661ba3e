"""Hostile or broken input is dropped and counted, never raised out of a service.

`Rejected(reason)` is the typed verdict "this message is at fault" (a ValueError, so callers that already treat bad
payloads as ValueError keep working). `Rejections` counts verdicts per key and reason ({key: {reason: n}}, what
each service's done report carries as `rejected`) and logs them rate-limited: the first per key and reason, then
at most one line per LOG_PERIOD_S.
"""
from __future__ import annotations

import logging
import math
import threading

from services import messages
from services.clock import wall_seconds

log = logging.getLogger("rotorlink.rejects")
LOG_PERIOD_S = 10.0

# Plausible magnitudes of a message's numbers (m, m/s, rad, rad/s, ...). Anything larger is not a flight of this
# helicopter; letting it into a controller or the network could overflow to NaN and stop the service.
MAX_ABS = 1.0e5
MAX_STAMP_NS = 2**62  # fits the int64 attachment and MCAP's u64 times with room for delays
MAX_SEQ = 2**40


class Rejected(ValueError):
    """A message refused for its own fault; `reason` is a short fixed phrase (the counter's key)."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class Rejections:
    """Per key and reason counters, thread-safe (zenoh callbacks count from their own thread)."""

    def __init__(self, owner: str = ""):
        self.owner = owner
        self.counts: dict[str, dict[str, int]] = {}
        self._logged: dict[tuple[str, str], float] = {}
        self._lock = threading.Lock()

    def count(self, key: str, reason: str) -> int:
        """One more refusal on `key` for `reason`, not logged (for a caller that logs its own way); the count."""
        with self._lock:
            per_key = self.counts.setdefault(key, {})
            n = per_key[reason] = per_key.get(reason, 0) + 1
        return n

    def add(self, key: str, reason: str, detail: str = "") -> int:
        n = self.count(key, reason)
        with self._lock:
            now = wall_seconds()
            last = self._logged.get((key, reason))
            if last is not None and now - last < LOG_PERIOD_S:
                return n
            self._logged[(key, reason)] = now
        log.warning("%s: rejected a message on %s (%s, %d so far)%s", self.owner or "?", key, reason, n,
                    f": {detail[:200]}" if detail else "")
        return n

    def reject(self, key: str, exc: Rejected) -> None:
        self.add(key, exc.reason, str(exc))

    def total(self) -> int:
        with self._lock:
            return sum(sum(v.values()) for v in self.counts.values())

    def as_dict(self) -> dict[str, dict[str, int]]:
        with self._lock:
            return {k: dict(v) for k, v in self.counts.items()}

    def merge(self, other: "Rejections | dict") -> dict[str, dict[str, int]]:
        """A new dict with both tallies summed (e.g. the node's decode failures and the service's own)."""
        out = self.as_dict()
        for k, per in (other.as_dict() if isinstance(other, Rejections) else other).items():
            dst = out.setdefault(k, {})
            for reason, n in per.items():
                dst[reason] = dst.get(reason, 0) + n
        return out


def check_message(msg, cls, *, max_abs: float = MAX_ABS) -> None:
    """Raise Rejected unless `msg` is a `cls` with a plausible stamp, seq and every number within max_abs."""
    if not isinstance(msg, cls):
        raise Rejected("wrong type", f"expected {cls.__name__}, got {type(msg).__name__}")
    stamp, seq = msg.stamp_ns, msg.seq
    if type(stamp) is not int or not 0 <= stamp <= MAX_STAMP_NS:
        raise Rejected("bad stamp", repr(stamp))
    if type(seq) is not int or not 0 <= seq <= MAX_SEQ:
        raise Rejected("bad seq", repr(seq))
    floats = messages.float_values(msg)  # one C-level pass for the common case; the loop below names the culprit
    # A finite sum means every value is finite; then the bounds are on the least and the greatest.
    if floats is not None and (not floats or (math.isfinite(sum(floats)) and -max_abs <= min(floats)
                                              and max(floats) <= max_abs)):
        return
    for name in msg.__struct_fields__:
        v = getattr(msg, name)
        if isinstance(v, float) and not (math.isfinite(v) and abs(v) <= max_abs):
            raise Rejected("out of range", f"{name}={v!r}")
