"""The mission protocol's upload side (MISSION_COUNT, MISSION_REQUEST_INT, MISSION_ITEM_INT, MISSION_ACK) and the
uploaded waypoints as a timed path (the `waypoints` scenario's CSV).

Only what can be flown is taken: MAV_CMD_NAV_WAYPOINT items in a global frame (latitude and longitude around the
configured home, altitude absolute or relative) or in MAV_FRAME_LOCAL_NED, finite, within MAX_RANGE_M of home,
at most MAX_ITEMS of them. Anything else ends the upload with the MISSION_ACK error that says why, and counts.
"""
from __future__ import annotations

import math

from services.mavlink.wire import mavlink

MAX_ITEMS = 500  # items in one mission (a 10 000-item upload is refused at its MISSION_COUNT)
MAX_RANGE_M = 2_000.0  # horizontal distance from home of any waypoint
MAX_ALT_M = 120.0  # height above home (the paper's helicopter flies within metres of it)
EARTH_R = 6_378_137.0  # m, WGS-84 equatorial radius (flat earth around home: errors < 1 mm at 2 km)
GLOBAL_ABS = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
START_HOLD_S = 2.0  # the path holds at home this long before the first leg


def to_ned(home: tuple[float, float, float], lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """North, east, down (m) of a WGS-84 point from home (lat, lon deg, alt m AMSL): flat earth."""
    lat0, lon0, alt0 = home
    n = math.radians(lat - lat0) * EARTH_R
    e = math.radians(lon - lon0) * EARTH_R * math.cos(math.radians(lat0))
    return n, e, -(alt - alt0)


def to_global(home: tuple[float, float, float], n: float, e: float, d: float) -> tuple[float, float, float]:
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(n / EARTH_R)
    lon = lon0 + math.degrees(e / (EARTH_R * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - d


class MissionError(ValueError):
    """An item that cannot be flown: `result` is the MAV_MISSION_RESULT the ACK carries."""

    def __init__(self, result: int, what: str):
        super().__init__(what)
        self.result = result


def waypoint(item, home) -> tuple[float, float, float, float]:
    """(north, east, down m, hold s) of one MISSION_ITEM_INT, or MissionError."""
    if item.command != mavlink.MAV_CMD_NAV_WAYPOINT:
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} is not a "
                           "NAV_WAYPOINT (16)")
    hold = item.param1
    if not math.isfinite(hold) or not 0.0 <= hold <= 3600.0:
        raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM1, f"item {item.seq}: hold {hold} s")
    if not math.isfinite(item.z):
        raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: altitude {item.z}")
    if item.frame in GLOBAL_ABS or item.frame in GLOBAL_REL:
        lat, lon = item.x * 1e-7, item.y * 1e-7
        if not -90.0 <= lat <= 90.0:
            raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"item {item.seq}: latitude {lat}")
        if not -180.0 <= lon <= 180.0:
            raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"item {item.seq}: longitude {lon}")
        alt = item.z + (home[2] if item.frame in GLOBAL_REL else 0.0)
        n, e, d = to_ned(home, lat, lon, alt)
    elif item.frame == mavlink.MAV_FRAME_LOCAL_NED:
        n, e, d = item.x * 1e-4, item.y * 1e-4, item.z
    else:
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame}")
    if math.hypot(n, e) > MAX_RANGE_M:
        raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"item {item.seq}: {math.hypot(n, e):.0f} m "
                           f"from home (at most {MAX_RANGE_M:.0f} m)")
    if not -MAX_ALT_M <= d <= 0.0:  # above home, not below it
        raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: {-d:.1f} m above home")
    return n, e, d, float(hold)


class MissionUpload:
    """A GCS's upload, item by item. `handle(msg)` returns the replies to send; `mission` is the accepted list of
    (north, east, down, hold) once the last item is in. `accepting` = False refuses every upload (in flight)."""

    def __init__(self, home: tuple[float, float, float], target: tuple[int, int], accepting: bool = True):
        self.home = home
        self.accepting = accepting
        self.mission: list[tuple[float, float, float, float]] | None = None
        self.problem = ""  # why the last upload was refused
        self._gcs = target  # (system, component) of the GCS that uploads
        self._count = 0
        self._items: list | None = None
        self.rejected: dict[str, int] = {}

    def handle(self, msg) -> list:
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            return self._on_count(msg)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg)
        return []

    def _ack(self, msg, result: int, what: str = "") -> list:
        if what:
            self.problem = what
            self.rejected["mission refused"] = self.rejected.get("mission refused", 0) + 1
        self._items = None
        return [mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                    mavlink.MAV_MISSION_TYPE_MISSION)]

    def _on_count(self, msg) -> list:
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return self._ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, f"mission type {msg.mission_type} unsupported")
        if not self.accepting:
            return self._ack(msg, mavlink.MAV_MISSION_DENIED, "no mission upload in flight (mission = wait)")
        if not 1 <= msg.count <= MAX_ITEMS:
            return self._ack(msg, mavlink.MAV_MISSION_NO_SPACE, f"{msg.count} items (1..{MAX_ITEMS})")
        self._count, self._items = msg.count, []
        self._gcs = (msg.get_srcSystem(), msg.get_srcComponent())
        return [self._request(0)]

    def _request(self, seq: int):
        return mavlink.MAVLink_mission_request_int_message(self._gcs[0], self._gcs[1], seq,
                                                           mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_item(self, msg) -> list:
        if self._items is None:
            self.rejected["item outside an upload"] = self.rejected.get("item outside an upload", 0) + 1
            return []
        if msg.get_type() == "MISSION_ITEM":  # the float form: lat/lon in degrees; take it as MISSION_ITEM_INT
            return self._ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, "MISSION_ITEM (use MISSION_ITEM_INT)")
        expected = len(self._items)
        if msg.seq != expected:  # a repeat or a jump: ask again for the one we need
            self.rejected["out of sequence"] = self.rejected.get("out of sequence", 0) + 1
            return [self._request(expected)]
        try:
            self._items.append(waypoint(msg, self.home))
        except MissionError as exc:
            return self._ack(msg, exc.result, str(exc))
        if len(self._items) < self._count:
            return [self._request(len(self._items))]
        self.mission, self.problem = self._items, ""
        return self._ack(msg, mavlink.MAV_MISSION_ACCEPTED)


def timed(mission, speed: float, z0: float = 0.0) -> list[tuple[float, float, float, float]]:
    """(t, north, east, down) of each waypoint: from home at t = 0, held START_HOLD_S, then straight legs at
    `speed` m/s, each waypoint held for its own hold time."""
    rows = [(0.0, 0.0, 0.0, z0), (START_HOLD_S, 0.0, 0.0, z0)]
    for n, e, d, hold in mission:
        t, pn, pe, pd = rows[-1]
        t += max(math.dist((pn, pe, pd), (n, e, d)) / speed, 0.1)
        rows.append((t, n, e, d))
        if hold > 0:
            rows.append((t + hold, n, e, d))
    return rows


def write_csv(path: str, rows) -> None:
    with open(path, "w") as f:
        f.write("t,x,y,z\n")
        f.writelines(f"{t!r},{n!r},{e!r},{d!r}\n" for t, n, e, d in rows)
