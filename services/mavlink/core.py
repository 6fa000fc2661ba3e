"""The vehicle side's core: rotorlink's aircraft as a MAVLink 2 vehicle (a helicopter), without I/O.

The gateway's shell hands it what the mesh carries (`on_pose`, `on_fix`, `on_ref`, `on_fault`) and the bytes a
GCS sent (`feed`); it sends each stream at its rate in the run's time (`tick`), answers the mission protocol, and
turns a GCS's SET_POSITION_TARGET_LOCAL_NED into a path message for the onboard (`targets`, when the options say
the onboard flies MAVLink's targets). Times are the run's (s from t = 0); `time_boot_ms` is that time.
"""
from __future__ import annotations

import math

from services.clock import to_ns
from services.mavlink.mission import MissionUpload, to_global
from services.mavlink.wire import Wire, mavlink, signature_counts
from services.messages import Ref

COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
# Stream periods (ms): ArduPilot's and PX4's usual telemetry rates for a GCS link. LOCAL_POSITION_NED goes out
# with every GPS fix instead (the fix rate, 10 Hz by default): it is what a ground station flies on.
PERIOD_MS = {"HEARTBEAT": 1000, "SYS_STATUS": 1000, "ATTITUDE": 100, "GLOBAL_POSITION_INT": 200,
             "POSITION_TARGET_LOCAL_NED": 200, "MISSION_CURRENT": 1000}
POS_VEL_MASK = 0x0DC0  # type_mask: position and velocity used; acceleration, yaw and yaw rate ignored
POS_MASK = 0x0DF8  # position only
USE_POS = 0x0007  # the bits that must be clear in a target's type_mask: it must carry a position
MAX_TARGET_M = 2_000.0
STATUSTEXT_LEN = 50
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)


class Rates:
    """When each stream is next due, in integer ms of run time (no drift over hours)."""

    def __init__(self, periods: dict[str, int]):
        self.periods = dict(periods)
        self.next = {name: 0 for name in periods}

    def due(self, t_ms: int) -> list[str]:
        out = []
        for name, period in self.periods.items():
            if t_ms >= self.next[name]:
                out.append(name)
                self.next[name] = (t_ms // period + 1) * period  # on the period's multiples; a gap is skipped
        return out


def statustext_chunks(text: str, ident: int) -> list:
    """STATUSTEXT messages for one text: MAVLink 2 splits a long one into 50-byte chunks sharing an id."""
    data = text.encode("ascii", "replace")[:STATUSTEXT_LEN * 20]  # char[50]: ASCII, no split characters
    parts = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)] or [b""]
    single = len(parts) == 1 and len(data) < STATUSTEXT_LEN
    return [mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, p, 0 if single else ident, n)
            for n, p in enumerate(parts)]


class VehicleCore:
    """`cfg`: services.mavlink.config.MavlinkConfig; `key`: the signing key (None: unsigned); `mission_times`: the
    flown path's waypoint times (s, for MISSION_CURRENT), if it is a mission."""

    def __init__(self, cfg, key: bytes | None, mission_times=(), unix_s: float | None = None):
        self.cfg = cfg
        self.home = (cfg.home_lat, cfg.home_lon, cfg.home_alt)
        self.wire = Wire(cfg.system_id, COMPONENT, key, unix_s)
        self.rates = Rates(PERIOD_MS)
        self.mission = MissionUpload(self.home, (255, 0), accepting=False)  # before take-off: preflight.py
        self.mission_times = tuple(mission_times)
        self.pose = None
        self.ref: Ref | None = None
        self.targets: list[Ref] = []  # a GCS's position targets as path messages, for the onboard
        self._target_seq = 0
        self._text_id = 0
        self.faults_sent = 0
        self.flying = False
        self.failsafe = False
        self.gcs: tuple[int, int] | None = None  # the last GCS heard

    # --- from the mesh ------------------------------------------------------------------------------------------
    def on_pose(self, pose) -> None:
        self.pose = pose
        self.flying = True

    def on_ref(self, ref: Ref) -> None:
        self.ref = ref

    def on_fix(self, fix) -> None:
        """A GPS fix (services.messages.Gps): LOCAL_POSITION_NED at the fix's own time."""
        self.wire.send(mavlink.MAVLink_local_position_ned_message(
            time_boot_ms(fix.stamp_ns), fix.x, fix.y, fix.z, fix.vx, fix.vy, fix.vz))

    def on_fault(self, fault) -> None:
        """Every fault as STATUSTEXT (severity WARNING), `source: what`."""
        if fault.source == "down link":  # the onboard's failsafe (services/onboard/failsafe.py): HEARTBEAT says it
            if "failsafe" in fault.what:
                self.failsafe = True
            elif fault.what.startswith("back"):
                self.failsafe = False
        self.on_text(f"{fault.source}: {fault.what}")
        self.faults_sent += 1

    # --- the streams --------------------------------------------------------------------------------------------
    def tick(self, t: float) -> None:
        t_ms = int(round(t * 1000))
        for name in self.rates.due(t_ms):
            msg = getattr(self, "_" + name.lower())(t_ms)
            if msg is not None:
                self.wire.send(msg)

    def _heartbeat(self, t_ms: int):
        mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.flying:
            mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_CRITICAL if self.failsafe else (
            mavlink.MAV_STATE_ACTIVE if self.flying else mavlink.MAV_STATE_STANDBY)
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_GENERIC,
                                                 mode, 0, state, 3)

    def _sys_status(self, t_ms: int):
        refused = sum(self.rejected().values())
        return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 0, 65535, -1, -1, 0,
                                                  min(refused, 65535), 0, 0, 0, 0)

    def _attitude(self, t_ms: int):
        p = self.pose
        if p is None:
            return None
        return mavlink.MAVLink_attitude_message(t_ms, p.phi, p.theta, p.psi, p.p, p.q, p.r)

    def _global_position_int(self, t_ms: int):
        p = self.pose
        if p is None:
            return None
        lat, lon, alt = to_global(self.home, p.x, p.y, p.z)
        (vn, ve, vd) = _world_velocity(p)
        hdg = int(round(math.degrees(p.psi) % 360.0 * 100)) % 36000
        return mavlink.MAVLink_global_position_int_message(
            t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), int(round(-p.z * 1000)),
            _cm(vn), _cm(ve), _cm(vd), hdg)

    def _position_target_local_ned(self, t_ms: int):
        r = self.ref
        if r is None:
            return None
        return mavlink.MAVLink_position_target_local_ned_message(
            t_ms, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL_MASK, r.x_d + r.cn_x, r.y_d + r.cn_y, r.z_d,
            r.vx_d + r.cn_dot_x, r.vy_d + r.cn_dot_y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _mission_current(self, t_ms: int):
        if not self.mission_times:
            return None
        seq = sum(1 for tw in self.mission_times if tw <= t_ms / 1000.0)
        return mavlink.MAVLink_mission_current_message(min(seq, len(self.mission_times) - 1))

    # --- from the GCS -------------------------------------------------------------------------------------------
    def feed(self, data: bytes, t: float, whole: bool = False) -> None:
        for msg in self.wire.parse(data, whole):
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            elif kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"):
                for reply in self.mission.handle(msg):
                    self.wire.send(reply)
                if self.mission.problem and kind == "MISSION_COUNT":
                    self.on_text(f"mission refused: {self.mission.problem}")
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                self._on_target(msg, t)
            elif kind == "MISSION_REQUEST_LIST":
                self.wire.send(mavlink.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, mavlink.MAV_MISSION_TYPE_MISSION))
            elif kind == "COMMAND_LONG":
                self.wire.send(mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_UNSUPPORTED))

    def on_text(self, text: str) -> None:
        self._text_id = self._text_id % 65535 + 1
        for m in statustext_chunks(text, self._text_id):
            self.wire.send(m)

    def _on_target(self, msg, t: float) -> None:
        """A position target (MAV_FRAME_LOCAL_NED, position used; velocity too unless masked): a path message
        stamped with the GCS's time_boot_ms, C_N folded in (the onboard flies x_d + C_N, v_d + Ċ_N)."""
        if self.cfg.targets != "mavlink":
            self.wire.refuse("target not taken (targets = ground)")
            return
        if msg.target_system not in (0, self.cfg.system_id):
            self.wire.refuse("other system")
            return
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy)
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or msg.type_mask & USE_POS \
                or not all(math.isfinite(v) and abs(v) < MAX_TARGET_M for v in values):
            self.wire.refuse("bad target")
            return
        use_vel = not msg.type_mask & 0x0018
        self.targets.append(Ref(stamp_ns=to_ns(msg.time_boot_ms / 1000.0), seq=self._target_seq,
                                x_d=msg.x, y_d=msg.y, z_d=msg.z,
                                vx_d=msg.vx if use_vel else 0.0, vy_d=msg.vy if use_vel else 0.0))
        self._target_seq += 1

    def take_targets(self) -> list[Ref]:
        out, self.targets = self.targets, []
        return out

    def rejected(self) -> dict[str, int]:
        out = signature_counts(self.wire)
        for reason, n in self.mission.rejected.items():
            out[reason] = out.get(reason, 0) + n
        return out


def time_boot_ms(stamp_ns: int) -> int:
    """A run-time stamp (ns) as MAVLink's uint32 time_boot_ms."""
    return max(0, min(stamp_ns // 1_000_000, 2**32 - 1))


def _cm(v: float) -> int:
    return max(-32767, min(32767, int(round(v * 100))))


def _world_velocity(pose):
    from services.plant.model import world_velocity
    from services.state import state_of

    return world_velocity(state_of(pose))
