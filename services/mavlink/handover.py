"""Where and when the flight of an external vehicle starts (--vehicle), without I/O: the hand-over.

The ground side takes the vehicle over at the first fix it accepts. That fix's time is the run's t = 0, so the
summary, the time series and the path all count from the hand-over, not from the vehicle's boot.

Where the path is flown depends on mavlink.path_origin:
- "handover": the path's (0, 0, 0) is where the vehicle is at hand-over. Every built-in scenario starts at its
  origin, so a hovering vehicle starts the path where it hovers, at its height;
- "local": the path is flown in the vehicle's local NED frame as given (a waypoints CSV in absolute coordinates).

Either way a hand-over that would yank the vehicle is refused before any target is sent: the path's first point
more than mavlink.max_handover_distance from the vehicle, or the vehicle moving faster than
mavlink.max_handover_speed relative to the path's start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Handover:
    t_boot: float  # s, the vehicle's time (time_boot_ms) at hand-over: the run's t = 0
    at: tuple[float, float, float]  # m, the vehicle's local NED position then
    offset: tuple[float, float, float]  # m, the path's frame to the vehicle's local NED frame

    def to_path(self, t_boot: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
        """A fix (vehicle time s, local NED m) in the run's time and the path's frame."""
        ox, oy, oz = self.offset
        return t_boot - self.t_boot, x - ox, y - oy, z - oz

    def to_vehicle(self, t: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
        """A target (run time s, path frame m) in the vehicle's time and local NED frame."""
        ox, oy, oz = self.offset
        return t + self.t_boot, x + ox, y + oy, z + oz

    def report(self) -> dict:
        return {"t_boot_s": self.t_boot, "at_m": list(self.at), "offset_m": list(self.offset)}


def hand_over(cfg, path, t_boot: float, pos, vel) -> Handover:
    """The hand-over at a fix (vehicle time s, position m and velocity m/s in local NED). `cfg`: the [mavlink]
    options; `path`: services.parts.Path. ValueError naming the option when it would be unsafe."""
    offset = tuple(pos) if cfg.path_origin == "handover" else (0.0, 0.0, 0.0)
    start, v_start, _ = path.sample(0.0)
    first = tuple(s + o for s, o in zip(start, offset))
    far = math.dist(first, pos)
    where = f"(mavlink.path_origin = {cfg.path_origin})"
    if far > cfg.max_handover_distance:
        raise ValueError(f"mavlink.max_handover_distance: the path starts at {_xyz(first)} m, {far:.2f} m from the "
                         f"vehicle at {_xyz(pos)} m local NED at hand-over, more than "
                         f"{cfg.max_handover_distance:g} m {where}")
    fast = math.dist(v_start, vel)
    if fast > cfg.max_handover_speed:
        raise ValueError(f"mavlink.max_handover_speed: the vehicle moves at {_xyz(vel)} m/s at hand-over, "
                         f"{fast:.2f} m/s from the path's start, more than {cfg.max_handover_speed:g} m/s")
    return Handover(t_boot, tuple(pos), offset)


def _xyz(v) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in v) + ")"
