"""Desired paths. A path is anything with `duration` (default run length, s) and `sample(t)` returning
position (x, y, z) and velocity and acceleration (N, E, D; m, m/s, m/s^2): services.parts.Path. Each built-in is
a frozen dataclass whose fields are its options (`[circle] diameter = 3.0`, `--set step.speed=0.2`)."""
from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass, fields

import numpy as np


def _check(obj, non_negative=()) -> None:
    """Every float field finite and > 0 (>= 0 for `non_negative`); the error names the field."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if f.type != "float":
            continue
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or v < 0 or (v == 0 and f.name not in non_negative):
            raise ValueError(f"{f.name} must be a {'non-negative' if f.name in non_negative else 'positive'} "
                             f"number, got {v!r}")


@dataclass(frozen=True)
class Step:
    """1.5 m longitudinal move at 0.1 m/s after `start` s of hover, then hover (paper §5.2)."""

    name = "step"
    distance: float = 1.5  # m north
    speed: float = 0.1  # m/s along the ramp
    start: float = 5.0  # s of hover before the ramp
    duration: float = 150.0  # s, the run's default length

    def __post_init__(self):
        _check(self, non_negative=("start",))

    @property
    def ramp_end(self) -> float:
        return self.start + self.distance / self.speed

    def sample(self, t: float):
        if t <= self.start:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if t >= self.ramp_end:
            return (self.distance, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        return (self.speed * (t - self.start), 0.0, 0.0), (self.speed, 0.0, 0.0), (0.0, 0.0, 0.0)


class _Lap:
    """A closed path flown once per `period` s (a dataclass field of the subclass); every float field positive."""

    def __post_init__(self):
        _check(self)

    def _turns(self, size: float, t: float, harmonics: int = 1):
        """Half of `size` (m), the rate w = 2 pi / period (rad/s) and (sin k w t, cos k w t) for k = 1 .. harmonics."""
        w = 2.0 * math.pi / self.period
        if harmonics == 1:  # the circle, per tick: 1 * w is w, so the same bits without the generator
            wt = w * t
            return 0.5 * size, w, (math.sin(wt), math.cos(wt))
        return 0.5 * size, w, *((math.sin(k * w * t), math.cos(k * w * t)) for k in range(1, harmonics + 1))


@dataclass(frozen=True)
class Circle(_Lap):
    """1.5 m diameter circle, one lap in 400 s, starting at the origin (on the circle) heading north."""

    name = "circle"
    diameter: float = 1.5  # m
    period: float = 400.0  # s per lap
    duration: float = 400.0  # s, the run's default length

    def sample(self, t: float):
        r, w, (s, c) = self._turns(self.diameter, t)
        return (r * s, r * (1.0 - c), 0.0), (r * w * c, r * w * s, 0.0), (-r * w * w * s, r * w * w * c, 0.0)

    def positions(self, t):
        """sample(t_i)[0] for every time of the array t (s), compiled: an array (len(t), 3), m. The same bits."""
        from services import jit

        out = np.zeros((len(t), 3))
        jit.compiled(circle_positions_into)(np.ascontiguousarray(t, dtype=float), 0.5 * self.diameter,
                                            2.0 * math.pi / self.period, out)
        return out


def circle_positions_into(t, r, w, out):
    """Circle.sample's position at each t[i] into out[i, :2] (its arithmetic, for numba)."""
    for i in range(len(t)):
        wt = w * t[i]
        out[i, 0] = r * math.sin(wt)
        out[i, 1] = r * (1.0 - math.cos(wt))


@dataclass(frozen=True)
class FigureEight(_Lap):
    """Figure-eight (lemniscate of Gerono on its side): x = a sin(w t), y = (a/2) sin(2 w t), a = length/2.
    Starts at the origin (its crossing point); one figure in `period` s; `length` (m) is its north extent and its
    east extent is half of it."""

    name = "figure8"
    length: float = 1.5  # m north; half of it east
    period: float = 400.0  # s per figure
    duration: float = 400.0  # s, the run's default length

    def sample(self, t: float):
        a, w, (s1, c1), (s2, c2) = self._turns(self.length, t, harmonics=2)
        return ((a * s1, 0.5 * a * s2, 0.0), (a * w * c1, a * w * c2, 0.0),
                (-a * w * w * s1, -2.0 * a * w * w * s2, 0.0))


@dataclass(frozen=True)
class Waypoints:
    """Timed waypoints from a CSV file with a header `t,x,y` (and optionally `z`): s, m north, m east, m down.
    Straight legs at constant velocity between them (acceleration 0), held at the first before its time and at
    the last after it. `file` is read when the options are (relative to the working directory); `duration`
    defaults to the last waypoint's time."""

    name = "waypoints"
    file: str = ""  # CSV with a header t,x,y[,z] (s, m north, m east, m down)
    duration: float | None = None  # s; none = the last waypoint's time

    def __post_init__(self):
        if not isinstance(self.file, str) or not self.file:
            raise ValueError("file: a CSV file of waypoints (header t,x,y[,z]) is required")
        t, p = _read_waypoints(self.file)  # kept outside the fields: the options are the file name
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_p", p)
        if self.duration is None:
            object.__setattr__(self, "duration", t[-1] if t[-1] > 0 else 1.0)
        elif isinstance(self.duration, bool) or not isinstance(self.duration, (int, float)) \
                or not math.isfinite(self.duration) or self.duration <= 0:
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration!r}")

    def sample(self, t: float):
        ts, ps = self._t, self._p
        if t <= ts[0]:
            return ps[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if t >= ts[-1]:
            return ps[-1], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        i = bisect.bisect_right(ts, t) - 1
        h = ts[i + 1] - ts[i]
        v = tuple((b - a) / h for a, b in zip(ps[i], ps[i + 1]))
        tau = t - ts[i]
        return tuple(a + vi * tau for a, vi in zip(ps[i], v)), v, (0.0, 0.0, 0.0)


def _read_waypoints(path: str):
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ValueError(f"file: cannot read {path!r}: {exc.strerror or exc}") from None
    if not rows or not {"t", "x", "y"} <= set(rows[0]):
        raise ValueError(f"file: {path!r} needs a header t,x,y[,z] and at least one row")
    t, p = [], []
    for n, row in enumerate(rows, start=2):
        try:
            vals = [float(row[k]) for k in ("t", "x", "y")] + [float(row.get("z") or 0.0)]
        except (TypeError, ValueError):
            raise ValueError(f"file: {path!r} line {n}: not a number in {row}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"file: {path!r} line {n}: non-finite value")
        if t and vals[0] <= t[-1]:
            raise ValueError(f"file: {path!r} line {n}: times must increase (t = {vals[0]:g} after {t[-1]:g})")
        t.append(vals[0])
        p.append(tuple(vals[1:]))
    return tuple(t), tuple(p)
