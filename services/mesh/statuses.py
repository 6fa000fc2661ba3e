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


class StatusReader:
    def __init__(self, run: str, services, me: str = "launcher"):
        self.run = run
        self.services = set(services)
        self.rejected = Rejections(me)

    def handle(self, msg, key: str | None, reports: dict, progress) -> None:
        """Apply one status to `reports` (service -> done report) and `progress` (plant position updates)."""
        try:
            check_message(msg, messages.Status)
            if key is not None and key != messages.key(self.run, graph.ctl(msg.service)):
                raise Rejected("service mismatch", f"{msg.service!r} on {key}")
            if msg.service not in self.services:
                return  # another tool's status (e.g. a viewer): not the run's business
            if msg.state == "done":
                reports[msg.service] = self._object(msg.message or "{}")
            elif msg.state == "error":
                reports.setdefault(msg.service, {})["error"] = msg.message
            elif msg.state == "running" and msg.service == "plant":
                pos = self._object(msg.message)
                x, y = pos.get("x"), pos.get("y")
                if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (x, y)):
                    raise Rejected("bad progress", repr(msg.message[:80]))
                progress.update(msg.t, {"x": float(x), "y": float(y)})
        except Rejected as exc:
            self.rejected.reject(key or "ctl", exc)

    @staticmethod
    def _object(text: str) -> dict:
        try:
            value = json.loads(text)
        except (ValueError, TypeError, RecursionError):
            raise Rejected("not JSON", repr(text[:80])) from None
        if not isinstance(value, dict):
            raise Rejected("not a JSON object", repr(text[:80]))
        return value

