"""The services' end-of-run reports: per-tick records sent as Series parts over the mesh, and put together again.

The launcher builds the run's time series from them (no shared disk); a log holds them too, so a run whose
services were started by hand (no launcher) is analysed from its MCAP alone. Pure: no zenoh, no files.
"""
from __future__ import annotations

import numpy as np

from services import graph, messages, state

PART_BYTES = 32_768  # raw bytes per part: ~44 kB of base64 JSON, under zenoh's 64 kB batch (no fragmentation
# on the low-latency transport)
PLANT_COLUMNS = ("t", *state.STATE_NAMES, *state.CONTROL_NAMES)  # per tick: the state and the applied command
PLANT_ROW = len(PLANT_COLUMNS)
ONBOARD_COLUMNS = ("cn_x", "cn_y")  # the compensation the onboard applied, per tick


def split(service: str, columns, rows: np.ndarray, t_ns: int) -> list[messages.Series]:
    """A (n, len(columns)) float array as Series parts, in order."""
    data = np.ascontiguousarray(rows, dtype="<f8").reshape(len(rows), len(columns))
    step = max(1, PART_BYTES // (8 * len(columns)))
    return [messages.Series(stamp_ns=t_ns, seq=seq, service=service, columns=list(columns), first_row=i,
                            rows=len(data[i:i + step]), total=len(data), data=data[i:i + step].tobytes())
            for seq, i in enumerate(range(0, max(1, len(data)), step))]


class Parts:
    """The Series parts of one service, put together. A part that does not fit the others is refused."""

    def __init__(self):
        self.parts: dict[int, messages.Series] = {}
        self.total: int | None = None
        self.columns: list[str] | None = None

    def add(self, msg: messages.Series) -> bool:
        width = len(msg.columns)
        if self.total is None:
            self.total, self.columns = msg.total, list(msg.columns)
        if (msg.total != self.total or list(msg.columns) != self.columns or width == 0 or msg.rows < 0
                or len(msg.data) != 8 * width * msg.rows or not 0 <= msg.first_row <= msg.total - msg.rows):
            return False
        self.parts[msg.first_row] = msg
        return True

    @property
    def complete(self) -> bool:
        if self.total is None:
            return False
        end = 0
        for first in sorted(self.parts):  # contiguous from row 0 to the last
            if first != end:
                return False
            end += self.parts[first].rows
        return end == self.total

    def array(self, columns, n_rows: int) -> np.ndarray | None:
        """The (n_rows, len(columns)) array, or None when incomplete or not of that shape."""
        if not self.complete or self.columns != list(columns) or self.total != n_rows:
            return None
        out = np.empty((n_rows, len(columns)))
        for first, p in self.parts.items():
            out[first:first + p.rows] = np.frombuffer(p.data, dtype="<f8").reshape(p.rows, len(columns))
        return out


def from_records(records, n_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """(plant rows, onboard compensation) from (key, Series) pairs; ValueError when either is incomplete."""
    parts = {"plant": Parts(), "onboard": Parts()}
    for key, msg in records:
        for name, p in parts.items():
            if key.endswith("/" + graph.report(name)) and msg.service == name:
                p.add(msg)
    return arrays(parts, n_ticks)


def arrays(parts: dict[str, Parts], n_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """(plant rows, onboard compensation) from each service's Parts; ValueError when either is incomplete."""
    rows = parts["plant"].array(PLANT_COLUMNS, n_ticks) if "plant" in parts else None
    cn = parts["onboard"].array(ONBOARD_COLUMNS, n_ticks) if "onboard" in parts else None
    if rows is None or cn is None:
        missing = [n for n, a in (("plant", rows), ("onboard", cn)) if a is None]
        raise ValueError(f"no complete time series from {' and '.join(missing)}")
    return rows, cn
