"""A frozen wind field for the ILC tests until h19dist's `wind-field` is in: a smooth force that is a function
of place, F(x, y) = amp (sin(k x + a) cos(k y + b), cos(k x + b) sin(k y + a)), k = 2 pi / wavelength. main's
Disturbance Protocol is sample(t), so it is read at the circle's own position at t (the helicopter is within
centimetres of it)."""
import math
from dataclasses import dataclass

from services.ground.trajectory import Circle


class PathWind:
    @dataclass(frozen=True)
    class Config:
        amp: float = 0.3  # m/s^2
        wavelength: float = 1.0  # m
        period: float = 100.0  # s, the circle's (diameter 1.5 m)

    def __init__(self, config, ctx):
        self.c = config
        self.path = Circle(period=config.period)
        self.k = 2 * math.pi / config.wavelength

    def force(self, x: float, y: float):
        a, k = self.c.amp, self.k
        return (a * math.sin(k * x + 0.3) * math.cos(k * y + 1.1), a * math.cos(k * x + 1.1) * math.sin(k * y + 0.3))

    def sample(self, t: float):
        (x, y, _), _, _ = self.path.sample(t)
        fx, fy = self.force(x, y)
        return (fx, fy, 0.0)
