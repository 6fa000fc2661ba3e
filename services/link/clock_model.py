"""The two hosts' clocks: the ground's clock against the helicopter's (the reference, = the run's time).

    ground(t) = t (1 + clock_drift_ppm 1e-6) + clock_offset

Each side writes its stamps in its own clock (the helicopter's Gps and the ground's Ref); the link emulator, which
stands for the physics, turns a sender's stamp back into the true send time. Integer ns both ways; the round trip
is exact for stamps on whole microseconds (every control tick) and within 1 ns otherwise.
"""
from __future__ import annotations

import math


class ClockModel:
    def __init__(self, offset_s: float = 0.0, drift_ppm: float = 0.0):
        for name, v in (("clock_offset", offset_s), ("clock_drift_ppm", drift_ppm)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"link config: {name} = {v!r}: must be a finite number")
        if abs(drift_ppm) > 1000.0:
            raise ValueError(f"link config: clock_drift_ppm = {drift_ppm!r}: must be within +-1000 ppm")
        self.offset_ns = int(round(offset_s * 1e9))
        self.rate = 1.0 + drift_ppm * 1e-6
        self.identity = self.offset_ns == 0 and drift_ppm == 0

    def ground_ns(self, true_ns: int) -> int:
        """What the ground's clock reads at true time `true_ns`."""
        if self.identity:
            return true_ns
        return int(round(true_ns * self.rate)) + self.offset_ns

    def true_ns(self, ground_ns: int) -> int:
        """The true time at which the ground's clock reads `ground_ns` (inverse of ground_ns)."""
        if self.identity:
            return ground_ns
        t = int(round((ground_ns - self.offset_ns) / self.rate))
        # At ns resolution a clock running slow maps two ns onto one, and float rounding can pick the neighbour:
        # stamps are written on control ticks (whole us), so a pre-image within 2 ns of a whole us is that us.
        us = round(t, -3)
        if abs(t - us) <= 2 and self.ground_ns(us) == ground_ns:
            return us
        for c in (t, t - 1, t + 1):
            if self.ground_ns(c) == ground_ns:
                return c
        return t


def make_clock(opts) -> ClockModel:
    """The ground's clock against the helicopter's (the run's time), from the run's options."""
    return ClockModel(opts.link.clock_offset, opts.link.clock_drift_ppm)
