"""The [mavlink] option table: where the gateway speaks MAVLink, the home it reports positions around, signing.

An endpoint is `udpout:HOST:PORT` (send to a GCS listening there), `udpin:HOST:PORT` (listen; reply to whoever
spoke last), `tcp:HOST:PORT` (connect to a server) or `tcpin:HOST:PORT` (listen for one client): pymavlink's own
spellings, so QGroundControl's and MAVProxy's instructions apply unchanged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

SCHEMES = ("udpout", "udpin", "tcp", "tcpin")
MISSIONS = ("none", "wait")
PATH_ORIGINS = ("handover", "local")


def parse_endpoint(text: str, field: str = "endpoint") -> tuple[str, str, int]:
    """(scheme, host, port) of an endpoint; ValueError naming `field` otherwise."""
    scheme, _, rest = str(text).partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in SCHEMES or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{field}: {text!r} is not one of {', '.join(s + ':HOST:PORT' for s in SCHEMES)}")
    return scheme, host, int(port)


def _number(name: str, value, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")


@dataclass(frozen=True)
class MavlinkConfig:
    endpoint: str = ""  # the gateway's MAVLink endpoint (--mavlink); empty = no gateway
    home_lat: float = 47.397742  # deg, WGS-84 latitude of the NED origin (GLOBAL_POSITION_INT)
    home_lon: float = 8.545594  # deg, longitude of the NED origin
    home_alt: float = 488.0  # m above mean sea level of the NED origin
    signing: bool = True  # MAVLink 2 signing with the run's key (<out>/auth/mavlink.key); false = unsigned
    system_id: int = 1  # this vehicle's MAVLink system id
    mission: str = "none"  # "wait": before take-off, wait for a GCS to upload the mission that is then flown
    mission_timeout: float = 120.0  # s (wall), how long "wait" waits for the upload
    speed: float = 0.5  # m/s, the uploaded mission's ground speed between waypoints
    targets: str = "ground"  # what the onboard flies: "ground" (rotorlink's) or "mavlink" (SET_POSITION_TARGET)
    key_file: str = ""  # --vehicle: the vehicle's signing key, hex (a rotorlink vehicle's <out>/auth/mavlink.key)
    path_origin: str = "handover"  # --vehicle: the path's (0, 0, 0) is "handover" (the vehicle then) or "local" (NED)
    max_handover_distance: float = 1.0  # m, --vehicle: furthest the path may start from the vehicle at hand-over
    max_handover_speed: float = 1.0  # m/s, --vehicle: largest vehicle - path velocity at hand-over

    def __post_init__(self):
        if self.endpoint:
            parse_endpoint(self.endpoint)
        _number("home_lat", self.home_lat, -90.0, 90.0)
        _number("home_lon", self.home_lon, -180.0, 180.0)
        _number("home_alt", self.home_alt, -500.0, 10_000.0)
        if not isinstance(self.signing, bool):
            raise ValueError(f"signing must be true or false, got {self.signing!r}")
        if isinstance(self.system_id, bool) or not isinstance(self.system_id, int) or not 1 <= self.system_id <= 250:
            raise ValueError(f"system_id must be an integer in 1..250, got {self.system_id!r}")
        if self.mission not in MISSIONS:
            raise ValueError(f"mission must be one of {', '.join(MISSIONS)}, got {self.mission!r}")
        _number("mission_timeout", self.mission_timeout, 0.1, 86_400.0)
        _number("speed", self.speed, 0.05, 20.0)
        if self.path_origin not in PATH_ORIGINS:
            raise ValueError(f"path_origin must be one of {', '.join(PATH_ORIGINS)}, got {self.path_origin!r}")
        _number("max_handover_distance", self.max_handover_distance, 0.0, 100.0)
        _number("max_handover_speed", self.max_handover_speed, 0.0, 20.0)
        if self.targets not in ("ground", "mavlink"):
            raise ValueError(f"targets must be ground or mavlink, got {self.targets!r}")
