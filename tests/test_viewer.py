"""Live view: the pure core, the layout, and end to end over real processes with a headless Foxglove client
(subprotocol foxglove.sdk.v1): a 1x run served live, a recorded MCAP replayed to a client, and --live leaving the
sim-clock result bit for bit as it was."""
import json
import math
import os
import socket
import subprocess
import sys
import threading

import jsonschema
import numpy as np
import pytest

from services import graph
from services import messages as m
from services.ground.trajectory import Circle, FigureEight, Step
from services.logger.reader import iter_records
from services.mesh.topology import free_tcp_ports
from services.viewer import core, layout
from services.viewer.layout import layout_json
from services.viewer.server import AddressError, parse_address
from tests.helpers.fox_client import collect_sync
from tests.helpers.launch import launch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAYOUT = os.path.join(ROOT, "docs", "foxglove-layout.json")


def pose(seq, t, x=0.0, y=0.0, psi=0.0):
    return m.Pose(stamp_ns=round(t * 1e9), seq=seq, x=x, y=y, z=0.0, u=0.0, v=0.0, w=0.0, phi=0.0, theta=0.0,
                  psi=psi, p=0.0, q=0.0, r=0.0)


def check_schemas(out):
    for topic, data in out:
        jsonschema.validate(json.loads(data), core.CHANNELS[topic])


# --- pure core ------------------------------------------------------------------------------------------------

def test_pose_gives_transform_pose_track_and_periodic_scene():
    view = core.ViewCore(Step(), 20.0)
    first = view.feed(graph.POSE, pose(0, 0.0, x=0.01, psi=math.pi / 2), 0)
    check_schemas(first)
    topics = [t for t, _ in first]
    assert topics.count(core.SCENE) == topics.count(core.TF) == topics.count(core.TF_STATIC) == 1
    track = json.loads(dict(first)[core.TRACK])
    assert track["x_d"] == 0.0 and track["ex_cm"] == pytest.approx(-1.0)  # desired - actual, cm
    q = json.loads(dict(first)[core.POSE])["pose"]["orientation"]
    assert (q["z"], q["w"]) == (pytest.approx(math.sqrt(0.5)), pytest.approx(math.sqrt(0.5)))  # yaw 90 deg
    scenes = [t for k in range(1, 250) for t, _ in view.feed(graph.POSE, pose(k, k * 0.02), k) if t == core.SCENE]
    assert len(scenes) == 2  # at 2 s and 4 s of run time
    t7 = json.loads(dict(view.feed(graph.POSE, pose(350, 7.0, x=0.2), 0))[core.TRACK])
    assert t7["x_d"] == pytest.approx(0.2) and t7["ex_cm"] == pytest.approx(0.0, abs=1e-9)  # on the step's ramp


def test_link_counts_survive_a_thinned_stream():
    view = core.ViewCore(Circle(), 10.0)
    gps = m.Gps(stamp_ns=0, seq=9, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0)
    view.feed(graph.GPS_LOST, m.Lost(stamp_ns=0, seq=2, lost_seq=7), 0)  # the third loss; notices 0, 1 not seen
    last = json.loads(view.feed(graph.GPS, gps, 0)[0][1])
    assert (last["sent"], last["lost"], last["loss_pct"]) == (10, 3, pytest.approx(30.0))


def test_the_loggers_setting_keeps_every_nth_tick():
    view = core.ViewCore(Circle(), 10.0, tick_every=5)
    kept = [k for k in range(20) if view.feed(graph.POSE, pose(k, k * 0.02), 0)]
    cmds = [k for k in range(20) if view.feed(graph.CMD, m.Cmd(stamp_ns=0, seq=k, lat=0.0, lon=0.0, col=0.0,
                                                                ped=0.0), 0)]
    assert kept == cmds == [0, 5, 10, 15]


def test_link_delay_loss_cn_commands_and_faults():
    view = core.ViewCore(Circle(), 10.0)
    gps = m.Gps(stamp_ns=1_000_000_000, seq=0, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, cn_x=0.1, comp=0.5)
    out = view.feed(graph.GPS, gps, 1_250_000_000)  # delivered up 250 ms after it was sent
    out += view.feed(graph.GPS_LOST, m.Lost(stamp_ns=1_100_000_000, seq=0, lost_seq=1), 1_100_000_000)
    out += view.feed(graph.GPS_SENT, gps, 1_000_000_000)
    out += view.feed(graph.CMD, m.Cmd(stamp_ns=0, seq=0, lat=0.1, lon=0.2, col=0.3, ped=0.4), 0)
    out += view.feed(graph.FAULTS_AIR, m.Fault(stamp_ns=2_000_000_000, seq=0, source="onboard",
                                               what="down link silent 0.50 s: failsafe"), 2_000_000_000)
    out += view.feed(graph.ctl("plant"), m.Status(stamp_ns=0, seq=0, service="plant", state="running"), 0)
    check_schemas(out)
    got = [(t, json.loads(d)) for t, d in out]
    link = [d for t, d in got if t == core.LINK["up"]]
    assert link[0]["delay_ms"] == pytest.approx(250.0) and link[0]["loss_pct"] == 0.0
    assert link[1]["lost"] == 1 and link[1]["sent"] == 2 and link[1]["loss_pct"] == pytest.approx(50.0)
    assert dict(got)[core.CN_APPLIED] == {"t": 1.0, "cn_x": 0.1, "cn_y": 0.0, "comp": 0.5}
    assert dict(got)[core.CMD]["ped"] == 0.4
    assert dict(got)[core.FAULT]["source"] == "onboard" and dict(got)[core.LOG]["level"] == core.WARNING
    assert len(got) == 6  # the status gave nothing


def test_flat_channels_plot_by_field():
    for topic, schema in core.CHANNELS.items():
        assert topic.startswith(core.PREFIX) and schema["title"]
        if schema["title"].startswith("rotorlink.view."):
            kinds = {p["type"] for name, p in schema["properties"].items()}
            assert kinds <= ({"number", "string"} if topic == core.FAULT else {"number"}), topic


def test_live_address():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    for bad in ("host:port", "70000", ":"):
        with pytest.raises(AddressError, match="--live"):
            parse_address(bad)


def test_layout_file_is_generated_and_names_only_view_topics_and_fields():
    with open(LAYOUT) as f:
        text = f.read()
    assert text == layout_json()  # regenerate: python -m services.viewer.layout docs/foxglove-layout.json
    configs = json.loads(text)["configById"]
    paths = [p["value"] for c in configs.values() for p in c.get("paths", [])]
    assert len(paths) >= 15
    for path in paths:
        topic, field = path.split(".", 1)
        assert field in core.CHANNELS[topic]["properties"], path
    three_d = next(c for k, c in configs.items() if k.startswith("3D!"))
    assert set(three_d["topics"]) <= set(core.CHANNELS) and three_d["followTf"] == core.MAP
    for config in configs.values():  # each app reads its own key
        assert config["foxglovePanelTitle"] == config["lichtblickPanelTitle"] != ""


def test_the_camera_sees_every_built_in_path_from_any_side():
    cam = json.loads(layout_json())["configById"]["3D!3d"]["cameraState"]
    target = np.array(cam["targetOffset"])
    half = math.atan(math.tan(math.radians(cam["fovy"] / 2)) * layout.MIN_ASPECT)  # the narrower, horizontal
    phi = math.radians(cam["phi"])
    pts = np.array([p.sample(p.duration * i / 50)[0] for p in (Step(), Circle(), FigureEight())
                    for i in range(51)]) * [1, -1, -1]  # NED -> map
    for theta in np.radians([0, 45, 90, 135, 180, 225, 270, 315]):
        eye = target + cam["distance"] * np.array([math.sin(phi) * math.cos(theta), math.sin(phi) *
                                                   math.sin(theta), math.cos(phi)])
        axis = (target - eye) / np.linalg.norm(target - eye)
        rays = (pts - eye) / np.linalg.norm(pts - eye, axis=1)[:, None]
        assert np.arccos(np.clip(rays @ axis, -1, 1)).max() < half, math.degrees(theta)


def test_frame_labels_do_not_pile_up_at_the_origin():
    three_d = json.loads(layout_json())["configById"]["3D!3d"]
    hidden = {k for k, v in three_d["transforms"].items() if v.get("visible") is False}
    assert len({f"frame:{core.MAP}", f"frame:{core.WORLD}"} - hidden) == 1  # the two share the origin
    assert three_d["scene"]["transforms"]["labelSize"] < 0.2  # the app's default, for a scene of a few metres


def test_live_needs_the_mesh(tmp_path):
    r = subprocess.run([sys.executable, "-m", "services.launch", "step", "--in-process", "--live", "8765",
                        "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "--live" in r.stderr


# --- end to end -------------------------------------------------------------------------------------------------

def test_a_busy_port_fails_at_start_naming_live(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "services.launch", "step", "--duration", "2", "--quiet",
                            "--out", str(tmp_path), "--live", str(port)], capture_output=True, text=True, cwd=ROOT,
                           timeout=60)
    assert r.returncode == 2 and f"--live 127.0.0.1:{port}" in r.stderr and "in use" in r.stderr
    assert not (tmp_path / "summary.json").exists()  # refused before the run (tests/test_bad_input.py)


def rate_hz(items) -> float:
    """Messages per second over the receive-time span."""
    t = [x[2] for x in items]
    return (len(t) - 1) / (t[-1] - t[0])


@pytest.mark.timeout(120)
@pytest.mark.wall
def test_a_live_1x_run_serves_every_channel_at_its_rate(live_wall_run):
    out, got, summary = live_wall_run
    assert {c["topic"] for c in got.channels.values()} == set(core.CHANNELS)
    assert {c["schemaName"] for c in got.channels.values() if c["topic"] == core.SCENE} == {"foxglove.SceneUpdate"}
    by = got.by_topic()
    poses = by[core.POSE]
    assert poses[-1][2] - poses[0][2] > 5.0  # most of the 8 s flight was seen
    for topic in (core.POSE, core.TF, core.TRACK, core.CMD):  # 50 Hz
        assert rate_hz(by[topic]) >= 40.0, topic
    for topic in (core.CN, core.CN_APPLIED, core.LINK["up"], core.LINK["down"]):  # 10 Hz GPS and path messages
        assert 8.0 <= rate_hz(by[topic]) <= 12.0, topic
    assert len(by[core.SCENE]) >= 3 and len(by[core.TF_STATIC]) >= 3  # every 2 s of run time: late joiners
    stamps = [json.loads(d)["timestamp"] for _, d, _ in poses]
    assert stamps == sorted(stamps, key=lambda s: (s["sec"], s["nsec"]))
    report = summary["services"]["viewer"]
    assert report["clients"] == 2 and report["served"][core.POSE] >= len(poses)
    assert report["reason"] == "flight done" and sum(report["overwritten"].values()) == 0
    assert summary["sim_s"] == pytest.approx(8.0)
    with open(out / "options.json") as f:
        assert "live" not in json.load(f)  # not a run option: the flight's options are the same without it


@pytest.mark.timeout(120)
@pytest.mark.wall
def test_a_replay_with_live_serves_the_recorded_messages_in_order(live_wall_run):
    out, _, _ = live_wall_run
    log = str(out / "run.mcap")
    recorded = [(topic, log_ns, bytes(data)) for topic, log_ns, _p, _s, data in iter_records(log)]
    assert {t for t, _, _ in recorded} >= set(core.CHANNELS) - {core.FAULT, core.LOG}  # the logger's /view/*
    port = free_tcp_ports(1)[0]
    proc = subprocess.Popen([sys.executable, "-m", "services.logger", "replay", log, "--rate", "50",
                             "--live", str(port)], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        got = collect_sync(f"ws://127.0.0.1:{port}", 60.0)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert [(t, log_ns, d) for t, log_ns, d, _ in got.messages] == recorded


def after_seeks(log, topics, times_ns):
    """What a viewer has after a seek to each time: the latest message of every topic at or before it."""
    latest, out, times = {}, [], list(times_ns)
    for topic, log_ns, _p, _s, data in iter_records(log, topics):
        while times and log_ns > times[0]:
            out.append(dict(latest))
            times.pop(0)
        latest[topic] = data
    return out + [dict(latest) for _ in times]


@pytest.mark.wall
def test_a_seek_anywhere_in_a_recording_restores_the_whole_scene(live_wall_run):
    out, _, _ = live_wall_run
    log = str(out / "run.mcap")
    transforms = [t for t, s in core.CHANNELS.items() if s is core.CHANNELS[core.TF]]
    first_scene = next(log_ns for _topic, log_ns, *_ in iter_records(log, [core.SCENE]))
    seeks = range(first_scene, 8 * 10**9, 10**8)  # every 0.1 s from the first scene on
    for seen in after_seeks(log, transforms + [core.SCENE], seeks):
        frames = {(tf["parent_frame_id"], tf["child_frame_id"]) for tf in map(json.loads, (
            seen[topic] for topic in transforms if topic in seen))}
        assert {(core.MAP, core.WORLD), (core.WORLD, core.HELI)} <= frames
        assert {e["id"] for e in json.loads(seen[core.SCENE])["entities"]} == {"desired path", "helicopter"}


def run_sim(out, live: bool):
    args = ["circle", "--duration", "120", "--delay", "0.1", "--loss", "5"]  # 120 s: a second or so of flight
    client = None
    if live:
        port = free_tcp_ports(1)[0]
        args += ["--live", str(port)]
        client = threading.Thread(target=collect_sync, args=(f"ws://127.0.0.1:{port}", 30.0), daemon=True)
    proc = launch(out, *args)
    if client:
        client.start()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    with open(out / "summary.json") as f:
        return json.load(f), np.load(out / "timeseries.npz")


@pytest.mark.timeout(180)
def test_live_leaves_the_sim_clock_result_bit_identical(tmp_path):
    ref_summary, ref = run_sim(tmp_path / "plain", live=False)
    summary, series = run_sim(tmp_path / "live", live=True)
    assert sorted(series.files) == sorted(ref.files)
    for name in ref.files:
        assert np.array_equal(series[name], ref[name]), name
    assert summary["error_cm"] == ref_summary["error_cm"] and summary["link"] == ref_summary["link"]
    assert summary["services"]["viewer"]["reason"] == "flight done" and "viewer" not in ref_summary["services"]
    served = summary["services"]["viewer"]["served"]  # what came in the flight's taps reached the client
    for topic in (core.POSE, core.CMD, core.CN, core.LINK["up"], core.LINK["down"]):
        assert served.get(topic, 0) > 0, (topic, served)
    logger = summary["services"]["logger"]
    assert logger["reason"] == "drained" and logger["short"] == {}  # the viewer announced nothing to drain
