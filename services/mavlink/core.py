"""The vehicle side's core: rotorlink's aircraft as a MAVLink 2 vehicle (a helicopter), without I/O.

The gateway's shell hands it what the mesh carries (`on_pose`, `on_fix`, `on_ref`, `on_fault`) and the bytes a
GCS sent (`feed`); it sends each stream at its rate in the run's time (`tick`), answers the mission protocol, and
turns a GCS's SET_POSITION_TARGET_LOCAL_NED into a path message for the onboard (`targets`, when the options say
the onboard flies MAVLink's targets). A GCS may set a stream's rate with MAV_CMD_SET_MESSAGE_INTERVAL, and its
HEARTBEAT says whether it is there (`gcs_report`). Times are the run's (s from t = 0); `time_boot_ms` is that time.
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
FIX = "LOCAL_POSITION_NED"
# What SET_MESSAGE_INTERVAL may change: every stream but HEARTBEAT, whose 1 Hz tells a GCS the link is alive.
ADJUSTABLE = {getattr(mavlink, "MAVLINK_MSG_ID_" + name): name for name in (*PERIOD_MS, FIX) if name != "HEARTBEAT"}
GCS_TIMEOUT_S = 5.0  # no GCS HEARTBEAT for this long (wall) is a lost GCS: ArduPilot's FS_GCS_TIMEOUT default
POS_VEL_MASK = 0x0DC0  # type_mask: position and velocity used; acceleration, yaw and yaw rate ignored
POS_MASK = 0x0DF8  # position only
USE_POS = 0x0007  # the bits that must be clear in a target's type_mask: it must carry a position
MAX_TARGET_M = 2_000.0
STATUSTEXT_LEN = 50
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)


class Rates:
    """When each stream is next due, in integer ms of run time (no drift over hours). A period of None: off."""

    def __init__(self, periods: dict[str, int]):
        self.default = dict(periods)
        self.periods: dict[str, int | None] = dict(periods)
        self.next = {name: 0 for name in periods}

    def set(self, name: str, period_ms: int | None) -> None:
        """A new period (ms; 0 = the default, None = off), in force from now: the stream is due at once."""
        self.periods[name] = self.default[name] if period_ms == 0 else period_ms
        self.next[name] = 0

    def is_due(self, name: str, t_ms: int, slack_ms: int = 0) -> bool:
        """`slack_ms`: how early a sample may come and still count for its period (fix stamps are floored ms)."""
        period = self.periods[name]
        if period is None or t_ms + slack_ms < self.next[name]:
            return False
        self.next[name] = ((t_ms + slack_ms) // period + 1) * period  # on the period's multiples; a gap is skipped
        return True

    def due(self, t_ms: int, names) -> list[str]:
        return [name for name in names if self.is_due(name, t_ms)]


def statustext_chunks(text: str, ident: int) -> list:
    """STATUSTEXT messages for one text: MAVLink 2 splits a long one into 50-byte chunks sharing an id."""
    data = text.encode("ascii", "replace")[:STATUSTEXT_LEN * 20]  # char[50]: ASCII, no split characters
    parts = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)] or [b""]
    single = len(parts) == 1 and len(data) < STATUSTEXT_LEN
    return [mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, p, 0 if single else ident, n)
            for n, p in enumerate(parts)]


class VehicleCore:
    """`cfg`: services.mavlink.config.MavlinkConfig; `key`: the signing key (None: unsigned); `mission_times`: the
    flown path's waypoint times (s, for MISSION_CURRENT), if it is a mission; `fix_ms`, `tick_ms`: how often a GPS
    fix and a pose come (ms), the fastest a GCS may ask for LOCAL_POSITION_NED and for the other streams."""

    def __init__(self, cfg, key: bytes | None, mission_times=(), unix_s: float | None = None, fix_ms: int = 100,
                 tick_ms: int = 10):
        self.cfg = cfg
        self.home = (cfg.home_lat, cfg.home_lon, cfg.home_alt)
        self.wire = Wire(cfg.system_id, COMPONENT, key, unix_s)
        self.fix_ms, self.tick_ms = fix_ms, tick_ms
        self.rates = Rates({**PERIOD_MS, FIX: fix_ms})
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
        self.gcs_heartbeats = 0
        self.gcs_lost = 0  # times its heartbeat stopped for GCS_TIMEOUT_S
        self._gcs_seen: float | None = None  # wall s of its last heartbeat; None: not there

    # --- from the mesh ------------------------------------------------------------------------------------------
    def on_pose(self, pose) -> None:
        self.pose = pose
        self.flying = True

    def on_ref(self, ref: Ref) -> None:
        self.ref = ref

    def on_fix(self, fix) -> None:
        """A GPS fix (services.messages.Gps): LOCAL_POSITION_NED at the fix's own time, every fix unless a GCS
        asked for fewer."""
        t_ms = time_boot_ms(fix.stamp_ns)
        if self.rates.is_due(FIX, t_ms, slack_ms=self.fix_ms // 2):
            self.wire.send(mavlink.MAVLink_local_position_ned_message(
                t_ms, fix.x, fix.y, fix.z, fix.vx, fix.vy, fix.vz))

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
        for name in self.rates.due(t_ms, PERIOD_MS):
            msg = getattr(self, "_" + name.lower())(t_ms)
            if msg is not None:
                self.wire.send(msg)

    def _heartbeat(self, t_ms: int):
        # No custom mode: with the flag set and custom_mode 0, MAVProxy read a helicopter's mode as ArduCopter's
        # STABILIZE; without it a GCS shows the base mode (guided, armed).
        mode = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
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
    def feed(self, data: bytes, t: float, whole: bool = False, wall: float = 0.0) -> None:
        """`wall`: the wall clock (s), which a GCS's heartbeat keeps whatever the run's clock."""
        for msg in self.wire.parse(data, whole):
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
                self._on_gcs(msg, wall)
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
            elif kind == "COMMAND_LONG" and msg.target_system in (0, self.cfg.system_id):
                result = mavlink.MAV_RESULT_UNSUPPORTED
                if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    result = self._set_interval(msg.param1, msg.param2)
                self.wire.send(mavlink.MAVLink_command_ack_message(msg.command, result))

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (param1 the message id, param2 the interval in us, 0 the default, -1 off):
        the result the COMMAND_ACK carries. Faster than its data comes (a fix, a pose) is refused (DENIED), not
        accepted and quietly slower."""
        name = ADJUSTABLE.get(int(msg_id)) if math.isfinite(msg_id) and msg_id == int(msg_id) else None
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if not (interval_us in (-1, 0) or 0 < interval_us < 1e12):  # NaN, infinite, or another negative
            return mavlink.MAV_RESULT_DENIED
        period = None if interval_us == -1 else int(round(interval_us / 1000.0))
        if interval_us > 0 and period < (self.fix_ms if name == FIX else self.tick_ms):
            return mavlink.MAV_RESULT_DENIED
        self.rates.set(name, period)
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_gcs(self, msg, wall: float) -> None:
        self.gcs = (msg.get_srcSystem(), msg.get_srcComponent())
        self.gcs_heartbeats += 1
        if self._gcs_seen is None and self.gcs_lost:
            self.on_text("GCS heartbeat back")
        self._gcs_seen = wall

    def check_gcs(self, wall: float) -> None:
        """A GCS whose heartbeat stopped for GCS_TIMEOUT_S is lost: counted and said (to any other listener).
        rotorlink's aircraft needs no GCS to fly: the down link's failsafe covers a lost ground."""
        if self._gcs_seen is not None and wall - self._gcs_seen > GCS_TIMEOUT_S:
            self._gcs_seen = None
            self.gcs_lost += 1
            self.on_text(f"GCS heartbeat lost: none for {GCS_TIMEOUT_S:g} s")

    def gcs_report(self) -> dict:
        return {"present": self._gcs_seen is not None, "system": self.gcs, "heartbeats": self.gcs_heartbeats,
                "lost": self.gcs_lost}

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
