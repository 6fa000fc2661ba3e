"""The ground station against an external MAVLink vehicle (`python -m services.launch SCENARIO --vehicle
mavlink:ENDPOINT`): the run's ground core (any compensator, services/ground/core.py make_ground) and both link
cores, at 1x, in this process.

- Fixes: every LOCAL_POSITION_NED (position and velocity) the vehicle streams is a GPS fix stamped with its
  time_boot_ms, put through the up link's model and handed to the ground when the link delivers it.
- Output: each ground sample (path + C_N, at the fix rate) goes through the down link's model and, when it is
  delivered, to the vehicle as SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, type_mask 0x0DC0 (position
  x_d + C_N and velocity v_d + Ċ_N used; acceleration, yaw and yaw rate ignored). Lost, late or cut-off samples
  are simply not sent: on a silent link the vehicle's own failsafe (or loiter) flies.
- Hand-over (services/mavlink/handover.py): the first fix accepted is the run's t = 0, and the path is flown
  from where the vehicle is then (mavlink.path_origin = "handover") or in its local NED frame as given ("local");
  a hand-over that would yank the vehicle is refused at start, before any target is sent. The vehicle's time is
  mapped to the wall clock by the least (arrival - time_boot_ms) seen.
- Keeping the link up: a HEARTBEAT (a GCS's) every second, and MAV_CMD_SET_MESSAGE_INTERVAL asking for
  LOCAL_POSITION_NED at the fix rate, at start and whenever the stream goes quiet; a refusal is counted and said
  once (an autopilot such as ArduPilot streams it on a port only once asked).
- Output files as for a simulated run: run.mcap (the fixes and path messages on their usual keys), summary.json
  and timeseries.npz, in the path's frame and the run's time. The error is measured at the fixes (the vehicle's
  own position), at the fix rate.
"""
from __future__ import annotations

import json
import math
import os
import time
import uuid

import numpy as np

from services import compose, graph, messages
from services.clock import to_ns
from services.ground.core import make_ground
from services.link.delivery import make_receiver
from services.inprocess import fault_list
from services.logger.recorder import Recorder, run_metadata
from services.mavlink import key as mavlink_key
from services.mavlink.core import FIX, POS_VEL_MASK, time_boot_ms
from services.mavlink.handover import Handover, hand_over
from services.mavlink.port import Port, PortError
from services.mavlink.wire import Wire, mavlink
from services.messages import Fault
from services.rejects import Rejected
from services.usage import UsageError

FIRST_FIX_S = 30.0  # how long to wait for the vehicle's first LOCAL_POSITION_NED
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
POLL_S = 0.002
HEARTBEAT_S = 1.0  # a GCS's heartbeat period: what autopilots' GCS-lost failsafes listen for
STREAM_QUIET_S = 1.0  # no LOCAL_POSITION_NED for this long (wall): ask for it again
REQUEST_EVERY_S = 1.0  # at most one stream request this often


def endpoint_of(vehicle: str) -> str:
    scheme, _, endpoint = vehicle.partition(":")
    if scheme != "mavlink" or not endpoint:
        raise UsageError(f"--vehicle {vehicle!r}: expected mavlink:ENDPOINT (e.g. mavlink:udpin:127.0.0.1:14550)")
    return endpoint


def fly_vehicle(opts, vehicle: str, out: str, quiet: bool = False):
    """Fly `opts`' path with its ground against the vehicle; returns (summary, series) like services.inprocess.run."""
    if opts.clock != "wall":
        opts = _wall(opts)
    try:
        port = Port(endpoint_of(vehicle), "--vehicle")
    except PortError as exc:
        raise UsageError(str(exc)) from None
    key = _key(opts.mavlink.key_file)
    try:
        return GroundSide(opts, port, key, out, quiet).fly()
    finally:
        port.close()


def _wall(opts):
    import dataclasses

    return dataclasses.replace(opts, clock="wall", mode="mesh")


def _key(path: str | None) -> bytes | None:
    """The vehicle's signing key: a file holding it in hex (a rotorlink vehicle's <out>/auth/mavlink.key)."""
    if not path:
        return None
    out = os.path.dirname(os.path.dirname(os.path.abspath(path)))
    try:
        return mavlink_key.load(out)
    except Exception as exc:
        raise UsageError(f"mavlink.key_file {path!r}: {exc}") from None


class GroundSide:
    def __init__(self, opts, port: Port, key: bytes | None, out: str, quiet: bool):
        self.opts, self.port, self.out, self.quiet = opts, port, out, quiet
        self.wire = Wire(GCS_SYSTEM, GCS_COMPONENT, key)
        self.ground = make_ground(opts)
        self.link_up, self.link_down = compose.make_links(opts)
        # Not strict on seq, as at any 1x receiving end: a ground starts at the vehicle's time, not at seq 0.
        self.up = make_receiver(opts, "up", self.link_up, strict_seq=False)
        self.down = make_receiver(opts, "down", self.link_down, strict_seq=False)
        self.run = f"r{uuid.uuid4().hex[:12]}"
        self.handover: Handover | None = None
        self.lag: float | None = None  # wall - the vehicle's time (s), the least seen
        self.stream = {"requests": 0, "acks": {}}  # SET_MESSAGE_INTERVAL sent; COMMAND_ACK results by name
        self._fix_wall: float | None = None  # when the last fix arrived
        self._next_request = self._next_heartbeat = 0.0
        self._refusal_said = False
        self._heartbeats = 0
        self.fixes: list[tuple[float, float, float, float]] = []  # (t, x, y, z) of every fix received
        self.faults: list = []
        self.sent = 0
        self._fix_seq = 0
        self._target_system = opts.mavlink.system_id
        self.rec = Recorder(os.path.join(out, "run.mcap"), {"rotorlink": run_metadata(opts.to_tree())})
        self._rec_seq: dict[str, int] = {}

    def now(self) -> float:
        """The run's time (s from the hand-over)."""
        return time.time() - self.lag - self.handover.t_boot

    def fly(self):
        try:
            return self._fly()
        finally:
            self.rec.close()

    def _fly(self):
        opts, dt, every = self.opts, self.opts.dt, self.opts.gps_every
        t0 = time.time()
        while self.handover is None:
            if time.time() - t0 > FIRST_FIX_S:
                raise UsageError(f"--vehicle: no LOCAL_POSITION_NED from {self.port.endpoint} in {FIRST_FIX_S:.0f} s"
                                 f" ({self._asked()})")
            self._keep_up()
            self._read()
            time.sleep(POLL_S)
        if not self.quiet:
            h = self.handover
            print(f"  hand-over at the vehicle's t = {h.t_boot:.2f} s, at ({h.at[0]:.2f}, {h.at[1]:.2f}, "
                  f"{h.at[2]:.2f}) m local NED (mavlink.path_origin = {opts.mavlink.path_origin})")
        k = every * max(0, math.floor(self.now() / (every * dt) + 0.5))
        self.ground.start_at(k, every)
        while k < opts.n_ticks:
            while self.now() < k * dt:
                self._keep_up()
                self._read()
                self._deliver_down()
                time.sleep(POLL_S)
            self._read()
            for msg, t_d_ns in self.up.due_timed(k):
                self._record(graph.GPS, msg, t_d_ns)
                self.ground.on_gps(msg, t_d_ns)
            ref = self.ground.tick(k)
            self._record(graph.REF_SENT, ref, to_ns(k * dt))
            try:
                self.down.arrive(ref, len(messages.encode(ref)), to_ns(k * dt))
            except Rejected:  # counted by the link end (summary: link_rejected)
                pass
            for f in self.ground.take_faults():
                self._fault(f)
            self._deliver_down()
            k += every
        return self._summary(time.time() - t0)

    def _fault(self, f) -> None:
        self.faults.append(f)
        self._record(graph.FAULTS_GROUND, f, f.stamp_ns)
        if not self.quiet:
            print(f"  fault at t = {f.stamp_ns * 1e-9:.2f} s: {f.source}: {f.what}")

    def _keep_up(self) -> None:
        """The ground's HEARTBEAT every HEARTBEAT_S, and the fix stream asked for at the fix rate: at start and
        whenever it goes quiet. Nothing before the port has a peer (udpin: until the vehicle spoke)."""
        wall = time.time()
        if not self.port.can_send:
            return
        if wall >= self._next_heartbeat:
            self.wire.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                             0, 0, mavlink.MAV_STATE_ACTIVE, 3))
            due = self._next_heartbeat + HEARTBEAT_S  # on the beat; after a stall (or the first), from now
            self._next_heartbeat = due if due > wall else wall + HEARTBEAT_S
            self._heartbeats += 1
        quiet = self._fix_wall is None or wall - self._fix_wall > STREAM_QUIET_S
        if wall >= self._next_request and (quiet or not self.stream["requests"]):
            interval_us = 1e6 * self.opts.dt * self.opts.gps_every  # the ground's fix rate
            self.wire.send(mavlink.MAVLink_command_long_message(
                self._target_system, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                getattr(mavlink, "MAVLINK_MSG_ID_" + FIX), interval_us, 0, 0, 0, 0, 0))
            self.stream["requests"] += 1
            self._next_request = wall + REQUEST_EVERY_S
        for data in self.wire.take():
            self.port.send(data)

    def _asked(self) -> str:
        acks = self.stream["acks"]
        return f"asked {self.stream['requests']} times" + (f", answered {acks}" if acks else ", no answer")

    def _on_ack(self, m) -> None:
        """COMMAND_ACK of the stream request: counted by result; a refusal said once."""
        if m.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        entry = mavlink.enums["MAV_RESULT"].get(m.result)
        name = entry.name if entry is not None else str(m.result)
        acks = self.stream["acks"]
        acks[name] = acks.get(name, 0) + 1
        if m.result != mavlink.MAV_RESULT_ACCEPTED and not self._refusal_said:
            self._refusal_said = True
            t = self.now() if self.handover is not None else 0.0
            self._fault(Fault(stamp_ns=to_ns(max(0.0, t)), seq=len(self.faults), source="vehicle",
                              what=f"refused SET_MESSAGE_INTERVAL for {FIX}: {name}"))

    def _read(self) -> None:
        for data in self.port.recv():
            for msg in self.wire.parse(data, self.port.datagrams):
                kind = msg.get_type()
                if kind == FIX:
                    self._on_fix(msg)
                elif kind == "COMMAND_ACK":
                    self._on_ack(msg)
        for data in self.wire.take():
            self.port.send(data)

    def _on_fix(self, m) -> None:
        values = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not all(math.isfinite(v) for v in values):
            self.wire.refuse("bad fix")
            return
        wall, t_boot = time.time(), m.time_boot_ms / 1000.0
        self._fix_wall = wall
        if self.handover is None:
            try:
                self.handover = hand_over(self.opts.mavlink, self.opts.path, t_boot, (m.x, m.y, m.z),
                                          (m.vx, m.vy, m.vz))
            except ValueError as exc:  # before any target is sent
                raise UsageError(str(exc)) from None
        self.lag = wall - t_boot if self.lag is None else min(self.lag, wall - t_boot)
        t, x, y, z = self.handover.to_path(t_boot, m.x, m.y, m.z)
        if t < 0:  # reordered from before the hand-over (or the vehicle rebooted)
            self.wire.refuse("before hand-over")
            return
        cn = self.ground.cn
        fix = messages.Gps(stamp_ns=to_ns(t), seq=self._fix_seq, x=x, y=y, z=z, vx=m.vx, vy=m.vy, vz=m.vz,
                           cn_x=cn[0], cn_y=cn[1])
        self._fix_seq += 1
        self.fixes.append((t, x, y, z))
        self._record(graph.GPS_SENT, fix, fix.stamp_ns)
        try:
            self.up.arrive(fix, len(messages.encode(fix)), to_ns(self.now()))
        except Rejected:  # a stale or forged stamp: refused and counted by the link end
            pass

    def _deliver_down(self) -> None:
        k_now = int(self.now() / self.opts.dt + 1e-9)
        for ref, t_d_ns in self.down.due_timed(k_now):
            self._record(graph.REF, ref, t_d_ns)
            t, x, y, z = self.handover.to_vehicle(ref.stamp_ns * 1e-9, ref.x_d + ref.cn_x, ref.y_d + ref.cn_y,
                                                  ref.z_d)
            self.wire.send(mavlink.MAVLink_set_position_target_local_ned_message(
                time_boot_ms(to_ns(t)), self._target_system, 1, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL_MASK,
                x, y, z, ref.vx_d + ref.cn_dot_x, ref.vy_d + ref.cn_dot_y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            self.sent += 1
        for data in self.wire.take():
            self.port.send(data)

    def _record(self, suffix: str, msg, t_ns: int) -> None:
        n = self._rec_seq.get(suffix, 0)
        self._rec_seq[suffix] = n + 1
        self.rec.record(messages.key(self.run, suffix), messages.encode(msg), max(0, t_ns), max(0, t_ns), n)

    def _summary(self, wall: float):
        opts = self.opts
        fx = np.array(self.fixes, dtype=float).reshape(-1, 4)
        desired = np.array([opts.path.sample(t)[0] for t in fx[:, 0]]).reshape(-1, 3)
        series = {"t": fx[:, 0], "x": fx[:, 1], "y": fx[:, 2], "z": fx[:, 3],
                  "x_d": desired[:, 0], "y_d": desired[:, 1], "z_d": desired[:, 2]}
        from services.inprocess import make_summary

        summary = make_summary(opts, series, wall, "mavlink", sim_s=opts.run_seconds, clock="wall")  # fixes at 10 Hz
        summary.update({
            "run_id": self.run, "status": "completed",
            "vehicle": {"endpoint": self.port.endpoint, "fixes": len(self.fixes), "targets_sent": self.sent,
                        "received": self.wire.received, "rejected": dict(self.wire.rejected),
                        "path_origin": opts.mavlink.path_origin, "handover": self.handover.report(),
                        "stream": self.stream, "heartbeats_sent": self._heartbeats},
            "link": {"up": self.link_up.stats_dict(), "down": self.link_down.stats_dict()},
            "link_rejected": {"up": dict(self.up.rejected), "down": dict(self.down.rejected)},
            "faults": fault_list(self.faults)})
        if self.ground.rct is not None:
            from services import parts

            summary["rct"] = {"fixes_used": self.ground.fixes_used, **parts.report(self.ground.rct)}
        json.dumps(summary)  # everything in it is plain
        return summary, series
