"""What the logger missed (pure): gaps in the per-key seq of keys whose seq counts every put of their owner.

In wall clock a put never waits for a reader that falls behind (docs/reliability.md): what the logger could not
take in time is lost on its link, and it learns so from the seqs. The aircraft's keys (graph.SEQUENCED) run from 0
to the end of the flight; a status key's seq starts again at 0 when its service is respawned. A jump further than
`max_gap` is not believed (a forgery on an open mesh) and is counted as a rejection instead.
"""
from __future__ import annotations

from services import graph
from services.rejects import Rejections


class Gaps:
    def __init__(self, prefix: str, max_gap: int, rejected: Rejections):
        self._keys = {prefix + k for k in graph.SEQUENCED}
        self._ctl = prefix + graph.ctl("")
        self._next: dict[str, int] = {}
        self.lost: dict[str, int] = {}  # key -> messages missing between those recorded
        self.max_gap = max_gap
        self.rejected = rejected

    def see(self, key: str, seq: int) -> None:
        if key not in self._keys and not key.startswith(self._ctl):
            return
        expect = self._next.get(key)
        if expect is not None and seq > expect:
            if seq - expect > self.max_gap:
                self.rejected.add(key, "seq jump", f"{seq}, expected {expect}")
                return
            self.lost[key] = self.lost.get(key, 0) + seq - expect
        if expect is None or seq >= expect or key.startswith(self._ctl):  # a status seq restarts with its service
            self._next[key] = seq + 1

    @property
    def any(self) -> bool:
        return bool(self.lost)


    def missing(self, announced: dict[str, int]) -> dict[str, int]:
        """Per key, the messages missing from the segment since its first: the gaps, and on the aircraft's keys
        those after the last one recorded that their owner announced. What came before a respawned logger's
        first message is in an earlier segment, not lost (the drain's `short` still counts it)."""
        out = dict(self.lost)
        for key in self._keys:
            if key in self._next and announced.get(key, 0) > self._next[key]:
                out[key] = out.get(key, 0) + announced[key] - self._next[key]
        return {k: n for k, n in sorted(out.items()) if n > 0}
