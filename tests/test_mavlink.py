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


def test_every_stream_at_its_rate(flight):
    summary, gcs, _ = flight
    assert gcs.got["HEARTBEAT"][0].type == mavlink.MAV_TYPE_HELICOPTER
    for name, period in PERIOD_MS.items():
        if name == "HEARTBEAT":
            continue
        msgs = gcs.got[name]
        stamps = [m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")]
        if stamps:  # in the run's time: exactly one per period
            assert set(b - a for a, b in zip(stamps, stamps[1:])) == {period}, name
        assert len(msgs) >= summary["sim_s"] * 1000 / period - 2, name
    fixes = [m.time_boot_ms for m in gcs.got["LOCAL_POSITION_NED"]]
    assert set(b - a for a, b in zip(fixes, fixes[1:])) == {100}  # every GPS fix, 10 Hz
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
