"""The launcher's reading of ctl/<service> statuses: whatever arrives, it is parsed or refused, never raised.

A status is believed only on its own key (ctl/<service> carries service's statuses), from a service of the run;
a done report must be a JSON object, a plant progress report a JSON object with finite x and y. Anything else is
a `Rejected`, counted per key and reason in `rejected` (the launcher's `rejected` in summary.json).
"""
from __future__ import annotations

import json
import math

from services import graph
from services import messages
from services.rejects import Rejected, Rejections, check_message


def announced(run: str | None, service: str, report: dict, max_count: int | None) -> dict[str, int]:
    """The `published` counts of a done report, believed only for keys `service` owns (graph.published_by) and
    up to `max_count` each; Rejected otherwise (shared by the launcher and the logger's drain)."""
    published = report.get("published", {})
    if not isinstance(published, dict):
        raise Rejected("unreadable done", "published is not an object")
    owned = None if run is None else {messages.key(run, suffix) for suffix in graph.published_by(service)}
    out = {}
    for k, n in published.items():
        if owned is not None and k not in owned:
            raise Rejected("not owner", f"{service} announced {k}")
        if type(n) is not int or n < 0 or (max_count is not None and n > max_count):
            raise Rejected("absurd count", f"{k}: {n!r}")
        out[k] = n
    return out


def max_announced(opts) -> int:
    """The most messages any one key of a run can carry: one per tick, twice over for link duplicates."""
    return 2 * opts.n_ticks + 16


class StatusReader:
    def __init__(self, run: str, services, me: str = "launcher", max_count: int | None = None):
        self.run = run
        self.services = set(services)
        self.max_count = max_count
        self.rejected = Rejections(me)

    def handle(self, msg, key: str | None, reports: dict, progress) -> bool:
        """Apply one status to `reports` (service -> done report) and `progress` (plant position updates); True
        when a done report was taken (a refused one is counted, and must not be answered)."""
        try:
            check_message(msg, messages.Status)
            if key is not None and key != messages.key(self.run, graph.ctl(msg.service)):
                raise Rejected("service mismatch", f"{msg.service!r} on {key}")
            if msg.service not in self.services:
                return False  # another tool's status (e.g. a viewer): not the run's business
            if msg.state == "done":
                report = self.object(msg.message or "{}")
                announced(self.run, msg.service, report, self.max_count)
                reports[msg.service] = report
                return True
            elif msg.state == "error":
                reports.setdefault(msg.service, {})["error"] = msg.message
            elif msg.state == "running" and msg.service == "plant":
                pos = self.object(msg.message)
                x, y = pos.get("x"), pos.get("y")
                if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (x, y)):
                    raise Rejected("bad progress", repr(msg.message[:80]))
                progress.update(msg.t, {"x": float(x), "y": float(y)})
        except Rejected as exc:
            self.rejected.reject(key or "ctl", exc)
        return False

    @staticmethod
    def object(text: str) -> dict:
        try:
            value = json.loads(text)
        except (ValueError, TypeError, RecursionError):
            raise Rejected("not JSON", repr(text[:80])) from None
        if not isinstance(value, dict):
            raise Rejected("not a JSON object", repr(text[:80]))
        return value

