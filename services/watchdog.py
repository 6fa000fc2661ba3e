"""The aircraft's watchdog (pure, no zenoh): in wall clock the plant and the onboard each judge their own deadline
misses against the run's budget, and the plant the flight envelope. Each cause trips once, as a Fault whose `what`
starts with PREFIX; the launcher then says the run did not complete (docs/reliability.md)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.clock import to_ns
from services.messages import Fault

PREFIX = "watchdog: "


@dataclass(frozen=True)
class WatchdogConfig:
    misses_per_1000: float = 10.0  # deadline misses allowed per 1000 ticks of the run, plant and onboard each
    max_error_m: float = 3.0  # envelope: horizontal distance from the path, m
    max_tilt_rad: float = 1.0  # envelope: |roll| and |pitch|, rad

    def __post_init__(self):
        for name in ("misses_per_1000", "max_error_m", "max_tilt_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)
                                               and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


class Watchdog:
    def __init__(self, cfg: WatchdogConfig, n_ticks: int, source: str):
        self.cfg, self.source = cfg, source
        self.budget = cfg.misses_per_1000 * n_ticks / 1000.0
        self.faults: list[Fault] = []
        self._tripped: set[str] = set()

    def misses(self, t: float, n: int, ticks: int) -> None:
        """`n` deadline misses so far, in `ticks` ticks."""
        if n > self.budget:
            self._trip(t, "deadlines", f"{n} deadline misses in {ticks} ticks, over the run's budget of "
                                       f"{self.budget:g} ({self.cfg.misses_per_1000:g} per 1000 ticks)")

    def envelope(self, t: float, x: float, y: float, phi: float, theta: float, x_d: float, y_d: float) -> None:
        """The true position and attitude at t against the path's (x_d, y_d)."""
        c = self.cfg
        error = math.hypot(x - x_d, y - y_d)
        if not error <= c.max_error_m:  # NaN too
            self._trip(t, "envelope", f"left the flight envelope: {error:.2f} m from the path "
                                      f"(limit {c.max_error_m:g} m)")
        tilt = max(abs(phi), abs(theta))
        if not tilt <= c.max_tilt_rad:
            self._trip(t, "envelope", f"left the flight envelope: attitude {tilt:.2f} rad "
                                      f"(limit {c.max_tilt_rad:g} rad)")

    def _trip(self, t: float, cause: str, what: str) -> None:
        if cause in self._tripped:
            return
        self._tripped.add(cause)
        self.faults.append(Fault(stamp_ns=max(0, to_ns(t)), seq=len(self.faults), source=self.source,
                                 what=PREFIX + what))

    def take(self) -> list[Fault]:
        out, self.faults = self.faults, []
        return out


def tripped(faults) -> list[str]:
    """`source: what` of the watchdog faults among Fault messages."""
    return [f"{f.source}: {f.what}" for f in faults if f.what.startswith(PREFIX)]
