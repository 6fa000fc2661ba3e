"""Desired paths. A path is anything with `name`, `duration` (default run length, s) and `sample(t)` returning
position (x, y, z) and velocity and acceleration (N, E, D; m, m/s, m/s^2). A new path is a few lines."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Step:
    """1.5 m longitudinal move at 0.1 m/s after `start` s of hover, then hover (paper §5.2)."""

    name = "step"
    distance: float = 1.5
    speed: float = 0.1
    start: float = 5.0
    duration: float = 150.0

    @property
    def ramp_end(self) -> float:
        return self.start + self.distance / self.speed

    def sample(self, t: float):
        if t <= self.start:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if t >= self.ramp_end:
            return (self.distance, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        return (self.speed * (t - self.start), 0.0, 0.0), (self.speed, 0.0, 0.0), (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Circle:
    """1.5 m diameter circle, one lap in 400 s, starting at the origin (on the circle) heading north."""

    name = "circle"
    diameter: float = 1.5
    period: float = 400.0
    duration: float = 400.0

    def sample(self, t: float):
        r = 0.5 * self.diameter
        w = 2.0 * math.pi / self.period
        s, c = math.sin(w * t), math.cos(w * t)
        return (r * s, r * (1.0 - c), 0.0), (r * w * c, r * w * s, 0.0), (-r * w * w * s, r * w * w * c, 0.0)


SCENARIOS = {"step": Step, "circle": Circle}


def make(name: str):
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}") from None
