"""The MAVLink gateway and ground side (services/mavlink), with pymavlink as the ground control station.

One sim-clock flight (module fixture) serves most assertions: a GCS that the project did not write uploads a
mission before take-off, listens to every stream, and throws signed, unsigned, badly signed and hostile MAVLink at
the vehicle in flight. The mission's run must equal the in-process run of the same waypoints (mesh = in-process).
"""
from __future__ import annotations

import collections
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from services.mavlink import key as mavlink_key  # noqa: E402
from services.mavlink.core import PERIOD_MS, VehicleCore  # noqa: E402
from services.mavlink.config import MavlinkConfig  # noqa: E402
from services.mavlink.mission import MAX_ITEMS, timed  # noqa: E402
from services.mavlink.wire import Wire, mavlink, new_key  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HOME = (47.397742, 8.545594, 488.0)
# Local NED waypoints (m): a 2 m square's three corners, the last held 1 s.
SQUARE = [(2.0, 0.0, 0.0, 0.0), (2.0, 2.0, 0.0, 0.0), (0.0, 2.0, 0.0, 1.0)]
SPEED = 0.5  # m/s, mavlink.speed's default
BAND_M = 0.35  # PD's lag on 0.5 m/s legs that start and stop at once: 0.30 m in process, disturbance on


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(*args, timeout=120):
    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.run([sys.executable, "-m", "services.launch", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def item(seq, n, e, d, hold=0.0, command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=mavlink.MAV_FRAME_LOCAL_NED):
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, hold, 0.0, 0.0, 0.0,
                                                    int(round(n * 1e4)), int(round(e * 1e4)), d)


class GCS(threading.Thread):
    """pymavlink's udpin connection as the ground control station: signs with the run's key once it exists,
    uploads `mission` (after `first`, a mission that cannot be flown), then records everything and, once the
    vehicle flies, sends signed, unsigned, wrongly signed and hostile messages."""

    def __init__(self, port: int, out: str, mission, first=None):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        # A sim-clock run streams faster than real time: room for its bursts while this thread waits for the GIL
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.out, self.mission, self.first = out, mission, first
        self.got = collections.defaultdict(list)
        self.acks = []
        self.sent = collections.Counter()
        self.stop = False

    def run(self):
        key_path = os.path.join(self.out, "auth", mavlink_key.KEY_FILE)
        while not os.path.exists(key_path) and not self.stop:
            time.sleep(0.02)
        self.conn.setup_signing(mavlink_key.load(self.out), sign_outgoing=True)
        if self.first is not None:
            self.upload(self.first)
        self.upload(self.mission)
        hostile_at = None
        while not self.stop:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self.got[m.get_type()].append(m)
            if m.get_type() == "ATTITUDE" and hostile_at is None and m.time_boot_ms > 1000:
                hostile_at = m.time_boot_ms
                self.hostile()

    def upload(self, items):
        mav = self.conn.mav
        while self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1) is None and not self.stop:
            pass
        mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        while not self.stop:
            m = self.conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=2)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                self.acks.append(m.type)
                return
            mav.send(items[m.seq])

    def hostile(self):
        mav, c = self.conn.mav, self.conn
        for _ in range(5):  # signed: taken
            mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
        bad_crc = bytearray(good)
        bad_crc[-15] ^= 0x5A  # the CRC's low byte (before the 13-byte signature)
        short = bytearray(good)
        short[1] -= 2  # the payload length says 2 bytes fewer than it carries
        unsigned = Wire(255, 190, None)
        wrong = Wire(255, 190, new_key())
        for w in (unsigned, wrong):
            for _ in range(4):
                w.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        unknown = bytes([0xFD, 2, 0, 0, 7, 255, 190, 0xF0, 0xFF, 0xFF, 1, 2, 0x12, 0x34])  # msg id 0xFFFFF0
        nan = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8, math.nan, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0)
        # 1000 unknown messages, 50 to a datagram (a flood of single ones may overflow the socket's buffer: the
        # kernel's drops are never seen, so never counted)
        frames = [bytes(bad_crc)] * 3 + [bytes(short)] * 3 + [unknown * 50] * 20 + unsigned.take() + wrong.take()
        for f in frames:
            c.write(f)
        mav.send(nan)
        mav.mission_count_send(1, 1, 10_000, mavlink.MAV_MISSION_TYPE_MISSION)  # refused: in flight, and too many
        self.sent.update({"bad crc": 3, "unknown message": 1000, "unsigned": 4, "bad signature": 4})
        self.short = 3


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("mav"))
    port = free_port()
    bad = [item(0, 1.0, 1.0, 0.0, command=mavlink.MAV_CMD_DO_JUMP)]
    mission = [item(i, n, e, d, hold) for i, (n, e, d, hold) in enumerate(SQUARE)]
    gcs = GCS(port, out, mission, first=bad)
    gcs.start()
    try:
        r = launch("circle", "--mavlink", f"udpout:127.0.0.1:{port}", "--set", "mavlink.mission=wait",
                   "--set", "mavlink.mission_timeout=30", "--set", "link.down.outages=[[4.0, 5.0]]",
                   "--out", out, "--quiet", "--no-logger")
        time.sleep(0.3)
    finally:
        gcs.stop = True
        gcs.join(5)
    assert r.returncode == 0, r.stderr
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    return summary, gcs, out


def at_its_period(stamps: list[int], period: int) -> bool:
    """Every gap a whole number of periods (never early, never off the grid), and at most 2 % of the messages
    missing: UDP on a loaded host loses a datagram now and then (a gap of 3 and 4 periods in one fresh-clone
    suite), which is the link's doing, not the stream's rate."""
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    missing = sum(g // period - 1 for g in gaps)
    return all(g > 0 and g % period == 0 for g in gaps) and missing <= 0.02 * (len(stamps) + missing)


def test_every_stream_at_its_rate(flight):
    summary, gcs, _ = flight
    assert gcs.got["HEARTBEAT"][0].type == mavlink.MAV_TYPE_HELICOPTER
    # In sim clock the GCS thread may join seconds of run time late on a loaded machine (2.8 s once, in a
    # fresh-clone suite): each stream must start within a second of the first message the GCS had at all.
    joined = min(m.time_boot_ms for msgs in gcs.got.values() for m in msgs[:1] if hasattr(m, "time_boot_ms"))
    for name, period in PERIOD_MS.items():
        if name == "HEARTBEAT":
            continue
        msgs = gcs.got[name]
        stamps = [m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")]
        if stamps:  # in the run's time: one per period, from the first second to the end
            assert at_its_period(stamps, period), name
            assert stamps[0] <= joined + 1000 and stamps[-1] >= summary["sim_s"] * 1000 - 2 * period, \
                (name, stamps[0], joined)
        else:
            assert len(msgs) >= summary["sim_s"] * 1000 / period - 2, name
    fixes = [m.time_boot_ms for m in gcs.got["LOCAL_POSITION_NED"]]
    assert at_its_period(fixes, 100)  # every GPS fix, 10 Hz
    assert len(gcs.got["HEARTBEAT"]) >= summary["sim_s"] - 1


def test_uploaded_mission_is_flown(flight):
    """The upload that can be flown is the path, and the run is the in-process run of that path, to 1e-9."""
    summary, gcs, out = flight
    assert gcs.acks[:2] == [mavlink.MAV_MISSION_UNSUPPORTED, mavlink.MAV_MISSION_ACCEPTED]
    assert summary["scenario"] == "waypoints"
    rows = timed(SQUARE, SPEED)
    assert summary["sim_s"] == pytest.approx(rows[-1][0], abs=0.03)
    from services.inprocess import run
    from services.options import build

    tree = {**summary["options"], "mode": "in-process", "logger": True, "mavlink": {}}
    ref, _ = run(build(tree))
    for axis in "xy":
        for stat in ("rms", "max"):
            assert summary["error_cm"][axis][stat] == pytest.approx(ref["error_cm"][axis][stat], abs=1e-7)
    assert max(summary["error_cm"][a]["max"] for a in "xy") < 100 * BAND_M
    current = [m.seq for m in gcs.got["MISSION_CURRENT"]]
    assert current == sorted(current) and current[-1] == len(rows) - 1


def test_every_fault_as_statustext(flight):
    summary, gcs, _ = flight
    texts = [m.text for m in gcs.got["STATUSTEXT"]]
    faults = [f"{f['source']}: {f['what']}" for f in summary["faults"]]
    assert len(faults) >= 2  # the down link's outage: failsafe on, then off
    for f in faults:
        assert any(f.startswith(t) or t.startswith(f[:50]) for t in texts), f


def test_signing_and_hostile_input_counted(flight):
    summary, gcs, _ = flight
    rep = summary["services"]["mavlink"]["mavlink"]
    assert rep["signed"] and rep["received"] >= 5  # the signed heartbeats (and the GCS's acks) were taken
    rejected = rep["rejected"]
    for reason, n in gcs.sent.items():
        assert rejected.get(reason, 0) >= n, (reason, rejected)
    # A frame's length byte that lies is caught by its CRC (computed over the claimed length); the bytes left over
    # are refused apart.
    broken = sum(rejected.get(r, 0) for r in ("bad crc", "bad length", "malformed"))
    assert broken >= gcs.sent["bad crc"] + gcs.short, rejected
    assert rejected.get("bad target", 0) + rejected.get("target not taken (targets = ground)", 0) >= 1
    assert rejected.get("mission refused", 0) >= 1  # the 10 000 items in flight


def test_core_refuses_everything_hostile():
    """The pure core alone: nothing it is fed raises, and each refusal is counted under its reason."""
    key = new_key()
    core = VehicleCore(MavlinkConfig(targets="mavlink", endpoint="udpin:127.0.0.1:1"), key)
    core.mission.accepting = True
    gcs = Wire(255, 190, key)
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 10_000, 0))
    gcs.send(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DC0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    gcs.send(mavlink.MAVLink_set_position_target_local_ned_message(
        20, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DC0, 1.0, 2.0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0))
    for data in gcs.take():
        core.feed(data, 0.0, whole=True)
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))  # an upload whose second item is NaN high
    gcs.send(item(0, 1.0, 0.0, 0.0))
    gcs.send(item(1, 1.0, 1.0, math.nan))
    for data in gcs.take():
        core.feed(data, 0.0, whole=True)
    import random

    rnd = random.Random(0)
    for _ in range(300):  # random bytes, some starting like a MAVLink 2 frame
        core.feed(bytes([0xFD]) + rnd.randbytes(rnd.randrange(1, 300)), 0.0, whole=True)
    acks = [m for m in gcs.parse(b"".join(core.wire.take())) if m.get_type() == "MISSION_ACK"]
    assert acks[0].type == mavlink.MAV_MISSION_NO_SPACE and MAX_ITEMS < 10_000
    assert acks[1].type == mavlink.MAV_MISSION_INVALID_PARAM7 and core.mission.mission is None
    targets = core.take_targets()
    assert [(t.x_d, t.y_d, t.vx_d) for t in targets] == [(1.0, 2.0, 0.5)]
    rejected = core.rejected()
    assert rejected["bad target"] == 1 and rejected["mission refused"] == 2
    assert sum(rejected.values()) >= 300


def test_a_forged_signature_does_not_lock_out_the_gcs():
    """A message signed with another key but a later timestamp on the GCS's stream is refused, and the GCS's own
    next message is still taken (pymavlink alone would take the forgery's timestamp as the stream's)."""
    key = new_key()
    vehicle, gcs = Wire(1, 1, key), Wire(255, 190, key, unix_s=time.time())
    forger = Wire(255, 190, new_key(), unix_s=time.time() + 60)  # same stream (link 0, 255/190), a later stamp
    got = []
    for w in (gcs, forger, gcs):
        w.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        got.append(len(vehicle.parse(b"".join(w.take()))))
    assert got == [1, 0, 1] and vehicle.mav.signing.badsig_count == 1


@pytest.mark.parametrize("flags, names", [
    (["--mavlink", "tcp:127.0.0.1:1"], "mavlink.endpoint 'tcp:127.0.0.1:1': cannot be opened"),
    (["--mavlink", "udpout:127.0.0.1:14550", "--set", "mavlink.home_lat=95"], "mavlink: home_lat"),
    (["--mavlink", "serial:/dev/ttyS0"], "mavlink: endpoint"),
    (["--vehicle", "px4:udpin:127.0.0.1:14550"], "--vehicle 'px4:udpin:127.0.0.1:14550'"),
    (["--vehicle", "mavlink:udpin:127.0.0.1:14550", "--controller", "rct-da"], "controller 'rct-da' sends a preview"),
])
def test_bad_input_one_line(tmp_path, flags, names):
    r = launch("circle", *flags, "--out", str(tmp_path / "run"), timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and names in r.stderr, r.stderr


def test_mission_that_cannot_be_flown_one_line(tmp_path):
    out = str(tmp_path / "run")
    os.makedirs(out)
    port = free_port()
    far = [item(0, 5_000.0, 0.0, 0.0)]  # 5 km from home
    gcs = GCS(port, out, far)
    gcs.start()
    try:
        r = launch("circle", "--mavlink", f"udpout:127.0.0.1:{port}", "--set", "mavlink.mission=wait",
                   "--set", "mavlink.mission_timeout=3", "--out", out, "--quiet", timeout=60)
    finally:
        gcs.stop = True
        gcs.join(5)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1, r.stderr
    assert "mavlink.mission" in err[0] and "item 0: 5000 m from home" in err[0]


def test_the_gateway_identity_follows_the_graph():
    from services.mesh import security

    assert "mavlink" in security.identities()
    assert "mavlink/target" in security.owned("mavlink") and "mavlink/target" in security.reads("ground")
    assert "mavlink/target" not in security.owned("ground") and security.reads("mavlink") == ["**"]


E2E_S = 8.0
E2E_DELAY = ["--delay", "0.1"]
E2E_TOL_M = 0.01  # see docs/mavlink.md: 1x scheduling, float32 fields


@pytest.mark.wall
def test_end_to_end_agrees_with_the_zenoh_run(tmp_path):
    """The ground side flies rotorlink's aircraft seen only as a MAVLink vehicle; the same options on zenoh.
    1x both, so not bit-equal (docs/mavlink.md): the tracked positions agree within E2E_TOL_M."""
    import numpy as np

    veh, gnd, ref = (str(tmp_path / n) for n in ("veh", "gnd", "ref"))
    os.makedirs(veh)
    mavlink_key.ensure(veh)
    port = free_port()
    env = {**os.environ, "PYTHONPATH": ROOT}
    common = ["circle", "--duration", str(E2E_S), "--quiet"]
    ground = subprocess.Popen([sys.executable, "-m", "services.launch", *common, *E2E_DELAY,
                               "--vehicle", f"mavlink:udpin:127.0.0.1:{port}",
                               "--set", f"mavlink.key_file={veh}/auth/mavlink.key", "--out", gnd],
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        v = launch(*common, "--clock", "wall", "--mavlink", f"udpout:127.0.0.1:{port}", "--no-logger",
                   "--set", "mavlink.targets=mavlink", "--out", veh)
        g_out, g_err = ground.communicate(timeout=60)
    finally:
        ground.kill()
    assert v.returncode == 0, v.stderr
    assert ground.returncode == 0, g_err
    z = launch(*common, *E2E_DELAY, "--clock", "wall", "--no-logger", "--out", ref)
    assert z.returncode == 0, z.stderr
    load = lambda d: (json.load(open(os.path.join(d, "summary.json"))),  # noqa: E731
                      dict(np.load(os.path.join(d, "timeseries.npz"))))
    (sv, tv), (sg, _), (sz, tz) = load(veh), load(gnd), load(ref)
    assert sg["vehicle"]["targets_sent"] >= E2E_S * 10 - 5 and sv["services"]["ground"]["forwarded"] > 0
    assert sg["link"]["down"]["sent"] >= E2E_S * 10 - 5
    # rotorlink's gateway took the ground's stream request and heard its signed heartbeat, about once a second
    assert sg["vehicle"]["stream"]["acks"] == {"MAV_RESULT_ACCEPTED": sg["vehicle"]["stream"]["requests"]}
    gcs = sv["services"]["mavlink"]["mavlink"]["gcs"]
    assert gcs["system"] == [255, mavlink.MAV_COMP_ID_MISSIONPLANNER] and gcs["heartbeats"] >= E2E_S - 1
    assert sg["vehicle"]["handover"]["offset_m"] == pytest.approx([0, 0, 0], abs=1e-3)  # it starts on the path
    from services.logger.reader import iter_records

    topics = collections.Counter(t.split("/", 2)[2] for t, *_ in iter_records(os.path.join(gnd, "run.mcap")))
    assert topics["air/gps"] == sg["vehicle"]["fixes"] and topics["air/ref"] == sg["vehicle"]["targets_sent"]
    assert topics["ground/gps"] >= sg["vehicle"]["fixes"] - 3 and topics["ground/ref"] >= E2E_S * 10 - 5
    diff = max(np.max(np.abs(tv[a] - tz[a])) for a in ("x", "y"))
    print(f"e2e: max |position difference| {100 * diff:.2f} cm; error x max {sv['error_cm']['x']['max']:.2f} vs "
          f"{sz['error_cm']['x']['max']:.2f} cm, y max {sv['error_cm']['y']['max']:.2f} vs "
          f"{sz['error_cm']['y']['max']:.2f} cm; ground side at the fixes x max {sg['error_cm']['x']['max']:.2f}")
    assert diff < E2E_TOL_M
    for axis in "xy":
        assert abs(sv["error_cm"][axis]["rms"] - sz["error_cm"][axis]["rms"]) < 100 * E2E_TOL_M


def test_the_gateway_honours_set_message_interval():
    """A GCS's MAV_CMD_SET_MESSAGE_INTERVAL sets a stream's rate, ACKed honestly: faster than its data comes, or
    the HEARTBEAT's 1 Hz, is not accepted."""
    from services.messages import Gps

    core = VehicleCore(MavlinkConfig(endpoint="udpin:127.0.0.1:1"), None, fix_ms=100, tick_ms=10)
    gcs = Wire(255, 190, None)
    fix_id, status_id = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_SYS_STATUS

    def ask(msg_id, interval_us):
        gcs.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                      interval_us, 0, 0, 0, 0, 0))
        core.feed(b"".join(gcs.take()), 0.0)
        return [m.result for m in gcs.parse(b"".join(core.wire.take())) if m.get_type() == "COMMAND_ACK"]

    def stream(t0_ms):  # 2 s of fixes and ticks: the stamps of what was sent
        for k in range(0, 2000, 10):
            if k % 100 == 0:
                core.on_fix(Gps(stamp_ns=(t0_ms + k) * 1_000_000 - 1, seq=k, x=0, y=0, z=0, vx=0, vy=0, vz=0))
            core.tick((t0_ms + k) / 1000)
        got = collections.defaultdict(list)
        for m in gcs.parse(b"".join(core.wire.take())):
            got[m.get_type()].append(getattr(m, "time_boot_ms", t0_ms))
        return got

    A, D, U = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
    assert ask(fix_id, 200_000) + ask(status_id, 500_000) == [A, A]
    assert ask(fix_id, 50_000) + ask(fix_id, math.nan) + ask(fix_id, -0.5) + ask(fix_id, math.inf) \
        + ask(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5) + ask(999_999, 1e6) + ask(math.nan, 1e6) == [D, D, D, D, U, U, U]
    got = stream(0)
    # fix stamps a ns early (floored to 199 ms, ...) still count for their period
    assert got["LOCAL_POSITION_NED"] == [max(0, k - 1) for k in range(0, 2000, 200)] and len(got["SYS_STATUS"]) == 4
    assert ask(fix_id, -1) == [A] and not stream(2000)["LOCAL_POSITION_NED"]
    assert ask(fix_id, 0) == [A] and len(stream(4000)["LOCAL_POSITION_NED"]) == 20  # the default: every fix


class HoverStub(threading.Thread):
    """A vehicle written with pymavlink (tcpin, as ArduPilot SITL listens), signing with `key`: it boots at
    BOOT_S, hovers at HOVER and streams LOCAL_POSITION_NED only once asked, at the interval asked for. It flies
    each position target exactly. STOP_S after the first request it forgets the stream (as a reboot of its
    telemetry would) until asked again; it accepts the first request and refuses (DENIED) the others, streaming
    all the same."""

    BOOT_S, HOVER, STOP_S = 50.0, (3.0, 0.0, -5.0), 1.5

    def __init__(self, port: int, key: bytes):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        self.heartbeats, self.requests, self.targets = [], [], []  # (wall, message) each
        self.stop = False

    def run(self):
        w0, pos, vel = time.time(), self.HOVER, (0.0, 0.0, 0.0)
        interval = forget_at = next_fix = None
        while not self.stop:
            wall = time.time()
            boot_ms = int(1000 * (self.BOOT_S + wall - w0))
            m = self.conn.recv_match(blocking=False)
            while m is not None:
                kind = m.get_type()
                if kind == "HEARTBEAT":
                    self.heartbeats.append((wall, m))
                elif kind == "COMMAND_LONG":
                    self.requests.append((wall, m))
                    interval, next_fix = m.param2 / 1e6, wall
                    forget_at = forget_at or wall + self.STOP_S
                    result = mavlink.MAV_RESULT_ACCEPTED if len(self.requests) == 1 else mavlink.MAV_RESULT_DENIED
                    self.conn.mav.command_ack_send(m.command, result)
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.targets.append((wall, m))
                    pos, vel = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
                m = self.conn.recv_match(blocking=False)
            if forget_at is not None and wall >= forget_at and len(self.requests) == 1:
                interval = None
            if interval and wall >= next_fix:
                self.conn.mav.local_position_ned_send(boot_ms, *pos, *vel)
                next_fix += interval
            time.sleep(0.002)


def fly_stub(tmp_path, **sets):
    """The ground side (in this process, PD) against a HoverStub: (summary, series, stub); an error raised
    carries the stub as `.stub`."""
    from services.mavlink.ground import fly_vehicle
    from services.options import build

    out = str(tmp_path)
    key_file = mavlink_key.ensure(out)
    key = mavlink_key.load(out)
    port = free_port()
    stub = HoverStub(port, key)
    stub.start()
    tree = {"scenario": "circle", "duration": 4.0, "mode": "mesh", "clock": "wall", "circle": {"period": 16.0},
            "mavlink": {"key_file": key_file, **sets}}
    try:
        return (*fly_vehicle(build(tree), f"mavlink:tcp:127.0.0.1:{port}", out, quiet=True), stub)
    except Exception as exc:
        exc.stub = stub
        raise
    finally:
        stub.stop = True
        stub.join(2)


@pytest.fixture(scope="module")
def handed_over(tmp_path_factory):
    return fly_stub(tmp_path_factory.mktemp("stub"))


@pytest.mark.wall
def test_the_ground_asks_for_the_stream_and_again_when_it_goes_quiet(handed_over):
    summary, _, stub = handed_over
    asks = [m for _, m in stub.requests]
    assert len(asks) >= 2 and {(m.command, m.param1, m.param2) for m in asks} == {
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)}  # 10 Hz
    quiet_from = stub.requests[0][0] + stub.STOP_S
    assert stub.requests[1][0] - quiet_from == pytest.approx(1.0, abs=0.3)  # STREAM_QUIET_S after it stopped
    stream = summary["vehicle"]["stream"]
    assert stream["acks"]["MAV_RESULT_ACCEPTED"] == 1 and stream["acks"]["MAV_RESULT_DENIED"] == len(asks) - 1
    said = [f for f in summary["faults"] if "refused SET_MESSAGE_INTERVAL" in f["what"]]
    assert len(said) == 1 and said[0]["source"] == "vehicle"  # once, however often refused


@pytest.mark.wall
def test_the_ground_sends_a_signed_gcs_heartbeat_at_1_hz(handed_over):
    summary, _, stub = handed_over
    beats = [(w, m) for w, m in stub.heartbeats]
    assert all(m.get_signed() and m.type == mavlink.MAV_TYPE_GCS and m.autopilot == mavlink.MAV_AUTOPILOT_INVALID
               for _, m in beats)
    gaps = [b[0] - a[0] for a, b in zip(beats, beats[1:])]
    assert len(beats) >= summary["sim_s"] and all(abs(g - 1.0) < 0.15 for g in gaps), gaps


@pytest.mark.wall
def test_the_path_starts_where_and_when_the_vehicle_is_handed_over(handed_over):
    """The vehicle hovers at (3, 0, -5) m, 50 s after its boot: the circle is flown from there, and the run's time
    starts at 0 at the hand-over."""
    import numpy as np

    from services.ground.trajectory import Circle

    summary, series, stub = handed_over
    h = summary["vehicle"]["handover"]
    assert h["offset_m"] == pytest.approx(list(stub.HOVER)) and h["t_boot_s"] == pytest.approx(stub.BOOT_S, abs=0.5)
    assert series["t"][0] == 0.0 and summary["sim_s"] == 4.0
    circle = Circle(period=16.0)
    for _, m in stub.targets:  # PD: the path itself, moved to the hover point, in the vehicle's time
        t = m.time_boot_ms / 1000 - h["t_boot_s"]
        want = np.add(circle.sample(t)[0], stub.HOVER)
        assert np.abs(np.subtract((m.x, m.y, m.z), want)).max() < 2e-3, (t, m)
    xs, ys = ([getattr(m, a) for _, m in stub.targets] for a in "xy")
    assert len(stub.targets) > 30 and max(xs) > 3.7 and max(ys) > 0.65  # a quarter lap from the hover point
    assert max(summary["error_cm"][a]["max"] for a in "xy") < 10  # a fix's lag at 0.3 m/s, not metres


@pytest.mark.wall
def test_an_unsafe_hand_over_is_refused_before_any_target(tmp_path):
    """mavlink.path_origin = "local" flies the circle from the local origin: 5.8 m from the hovering vehicle."""
    from services.usage import UsageError

    with pytest.raises(UsageError, match=r"mavlink.max_handover_distance: .* 5.83 m from the vehicle") as refused:
        fly_stub(tmp_path, path_origin="local")
    assert refused.value.stub.requests and not refused.value.stub.targets


def test_a_local_ned_waypoints_file_flies_where_it_says(tmp_path):
    """path_origin = "local": a file in the vehicle's own frame is flown as given (in the run's time from the
    hand-over); flown from the hand-over point instead it would start 5.8 m away, and is refused."""
    from services.ground.trajectory import Waypoints
    from services.mavlink.handover import hand_over

    csv = tmp_path / "abs.csv"
    csv.write_text("t,x,y,z\n0,3,0,-5\n10,4,0,-5\n")
    path, hover, still = Waypoints(file=str(csv)), (3.05, 0.0, -5.0), (0.0, 0.0, 0.0)
    h = hand_over(MavlinkConfig(path_origin="local"), path, 50.0, hover, still)
    assert h.to_vehicle(2.0, *path.sample(2.0)[0]) == pytest.approx((52.0, 3.2, 0.0, -5.0))
    assert h.to_path(52.0, 3.2, 0.0, -5.0) == pytest.approx((2.0, 3.2, 0.0, -5.0))
    with pytest.raises(ValueError, match=r"max_handover_distance: .* 5.83 m .*path_origin = handover"):
        hand_over(MavlinkConfig(), path, 50.0, hover, still)
    with pytest.raises(ValueError, match=r"max_handover_speed: .* 1.50 m/s from the path's start"):
        hand_over(MavlinkConfig(path_origin="local"), path, 50.0, hover, (0.0, 0.0, 1.5))
