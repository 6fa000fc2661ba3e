"""Replay and the logger service over real zenoh sessions (peer mode, unix sockets in tmp dirs)."""
import asyncio
import json
import os
import signal
import subprocess
import sys

import pytest

from services import messages as m
from services.clock import wall_seconds
from services.logger.reader import check_file, iter_records, read_metadata
from services.logger.recorder import Recorder
from services.mesh import Node, build_config, unix_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.timeout(60)
LOG_MS = [0, 10, 60, 61, 200, 350, 351, 500]  # recorded log times, irregular on purpose
# Pacing tolerance: the gaps are 50-150 ms; a loaded 2-core machine adds up to ~10 ms of wake-up. These tests run
# with the CPU-bound ones (all at the same priority), not beside 1x flights, whose aircraft run at nice -10.
PACE_MS = 15.0


def pose(seq, stamp_ns):
    return m.Pose(stamp_ns=stamp_ns, seq=seq, x=0.1 * seq, y=0.0, z=-1.0, u=0.0, v=0.0, w=0.0,
                  phi=0.0, theta=0.0, psi=0.0, p=0.0, q=0.0, r=0.0)


@pytest.fixture
def log_file(tmp_path):
    """Poses and GPS fixes of run 'rp' at LOG_MS, written out of log-time order (as the link's future deliveries)."""
    path = str(tmp_path / "rec.mcap")
    with Recorder(path, {"run": {"run": "rp"}}) as rec:
        for i, ms in reversed(list(enumerate(LOG_MS))):
            t = (1000 + ms) * 1_000_000  # the run's clock is 1 s in
            key = m.key("rp", "heli/pose" if i % 2 == 0 else "air/gps")
            msg = pose(i, t - 5) if i % 2 == 0 else m.Gps(stamp_ns=t - 5, seq=i, x=1.0, y=2.0, z=3.0, vx=0.0,
                                                          vy=0.0, vz=0.0)
            rec.record(key, m.encode(msg), t, t - 5, i)
    return path


@pytest.fixture
def mesh(tmp_path):
    topo = unix_mesh(tmp_path, ["test", "proc"])
    yield topo
    topo.cleanup()


def spawn(args, mesh):
    return subprocess.Popen([sys.executable, "-m", "services.logger", *args, *mesh["proc"].args()], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc, timeout=20):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"process did not finish: {err}")
    return proc.returncode, out, err


def listen(mesh, key_expr, args, n_expected, timeout=15.0):
    """Subscribe in this process (callback thread stamps arrival), run the replay CLI, collect n messages."""
    got = []
    session = __import__("zenoh").open(build_config(mesh["test"].listen, mesh["test"].connect))
    try:
        def on_sample(s):
            got.append((str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes(), wall_seconds()))

        sub = session.declare_subscriber(key_expr, on_sample)
        proc = spawn(["replay", *args], mesh)
        rc, _, err = finish(proc, timeout)
        assert rc == 0, err
        deadline = wall_seconds() + 2.0
        while len(got) < n_expected and wall_seconds() < deadline:
            asyncio.run(asyncio.sleep(0.01))
        sub.undeclare()
    finally:
        session.close()
    return got


def test_replay_at_1x_keeps_order_timing_bytes_and_attachment(log_file, mesh):
    recorded = list(iter_records(log_file))
    recorded = [r for r in recorded if not r[0].endswith("/foxglove")]
    got = listen(mesh, "rotorlink/rp/**", [log_file], len(recorded))
    assert [(g[0], g[1]) for g in got] == [(r[0], r[4]) for r in recorded]
    assert [int.from_bytes(g[2], "little", signed=True) for g in got] == [r[1] for r in recorded]
    t0 = got[0][3]
    for g, ms in zip(got, LOG_MS):
        assert abs((g[3] - t0) * 1e3 - ms) < PACE_MS, [round((x[3] - t0) * 1e3, 2) for x in got]


def test_replay_rate_prefix_topics_window(log_file, mesh):
    got = listen(mesh, "**", [log_file, "--rate", "2", "--prefix", "other/run", "--topics", "heli/pose",
                              "--start", "1.05", "--end", "1.4"], 3)
    assert [g[0] for g in got] == ["other/run/heli/pose"] * 3
    seqs = [m.decode("pose", g[1]).seq for g in got]
    assert seqs == [2, 4, 6]  # 60, 200 and 351 ms
    assert abs((got[2][3] - got[0][3]) * 1e3 - (351 - 60) / 2) < PACE_MS


def test_replay_derived_channel_only_when_named(log_file, mesh):
    got = listen(mesh, "rotorlink/rp/**", [log_file, "--fast", "--topics", "heli/pose/foxglove"], 4)
    assert {g[0] for g in got} == {"rotorlink/rp/heli/pose/foxglove"} and len(got) == 4


def test_replay_bad_file_exits_2(tmp_path, mesh):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"garbage")
    rc, _, err = finish(spawn(["replay", str(bad)], mesh))
    assert rc == 2 and "bad.mcap" in err


# --- logger service -------------------------------------------------------------------------------------------
def options_file(tmp_path):
    """Wall clock: the logger subscribes to every key, as these fake services expect (in sim clock the lockstep
    keys reach it in Tap batches instead: tests/test_tap.py)."""
    path = tmp_path / "options.json"
    path.write_text(json.dumps({"scenario": "circle", "controller": "pd", "seed": 7, "mode": "mesh",
                                "clock": "wall"}))
    return str(path)


async def fake_service(mesh, run, n, done=True, stop=False, bad=True):
    """A fake plant (heli/pose's owner, so the logger believes its count): barrier with the logger, n poses,
    a bad payload, then done (or a launcher stop)."""
    async with Node(build_config(mesh["test"].listen, mesh["test"].connect), name="fake") as node:
        ctl = node.subscribe(m.key(run, "ctl/logger"))
        pub = node.publisher(m.key(run, "heli/pose"))
        await node.barrier(run, "plant", ["logger"], 15.0, publishers=[pub])
        for i in range(n):
            pub.put(pose(i, i * 20_000_000), i * 20_000_000 + 7)
        if bad:
            node.publisher(m.key(run, "heli/cmd")).put_raw(b"{not json", 0)
        if done:
            node.status(run, "plant", "done", json.dumps({"published": {pub.key: n}}))
        if stop:
            node.status(run, "launcher", "stop")
        while True:
            item = await ctl.recv_timeout(15.0)
            assert item is not None, "no done status from the logger"
            if item.msg.state == "done":
                return json.loads(item.msg.message)


def start_logger(tmp_path, mesh, run, *extra):
    return spawn(["record", "--run", run, "--out", str(tmp_path / "out"), "--options", options_file(tmp_path),
                  "--expect", "plant,logger", *extra], mesh)


def test_logger_records_everything_and_drains(tmp_path, mesh):
    proc = start_logger(tmp_path, mesh, "lg")
    try:
        n = 3000
        t0 = wall_seconds()
        report = asyncio.run(fake_service(mesh, "lg", n))
        elapsed = wall_seconds() - t0
        rc, _, err = finish(proc)
    finally:
        proc.kill()
    assert rc == 0, err
    key = m.key("lg", "heli/pose")
    assert report["recorded"][key] == n and report["bad"] == 1 and report["short"] == {}, report
    path = str(tmp_path / "out" / "run.mcap")
    check_file(path)
    rows = [r for r in iter_records(path) if r[0] == key]
    assert [r[3] for r in rows] == list(range(n))  # sequence = seq, nothing lost, in order
    assert all(r[1] == r[2] + 7 for r in rows)  # log_time = attachment, publish_time = stamp_ns
    assert rows[5][4] == m.encode(pose(5, 5 * 20_000_000))  # bytes as sent
    topics = {r[0] for r in iter_records(path)}
    assert m.key("lg", "ctl/plant") in topics and m.key("lg", "heli/cmd") not in topics
    meta = read_metadata(path)["run"]
    assert meta["run"] == "lg" and meta["seed"] == "7" and meta["mode"] == "mesh"
    assert json.loads(meta["options_json"])["scenario"] == "circle"
    print(f"logger: {n} poses (+ derived) in {elapsed:.2f} s wall including start-up")


def test_logger_reports_short_keys_after_drain_timeout(tmp_path, mesh):
    proc = start_logger(tmp_path, mesh, "sh", "--drain-timeout", "0.5")
    try:
        async def lying_service():  # announces more than it sends
            async with Node(build_config(mesh["test"].listen, mesh["test"].connect), name="fake") as node:
                ctl = node.subscribe(m.key("sh", "ctl/logger"))
                pub = node.publisher(m.key("sh", "heli/pose"))
                await node.barrier("sh", "plant", ["logger"], 15.0, publishers=[pub])
                pub.put(pose(0, 0), 0)
                node.status("sh", "plant", "done", json.dumps({"published": {pub.key: 5}}))
                item = await ctl.recv_timeout(15.0)
                while item is not None and item.msg.state != "done":
                    item = await ctl.recv_timeout(15.0)
                return json.loads(item.msg.message)

        report = asyncio.run(lying_service())
        rc, _, err = finish(proc)
    finally:
        proc.kill()
    assert rc == 0
    assert report["short"] == {m.key("sh", "heli/pose"): [1, 5]} and report["reason"] == "drain timeout"
    assert "short keys" in err


def test_logger_stop_and_sigterm_finish_the_file(tmp_path, mesh):
    proc = start_logger(tmp_path, mesh, "st")
    try:
        report = asyncio.run(fake_service(mesh, "st", 10, done=False, stop=True))
        rc, _, _ = finish(proc)
    finally:
        proc.kill()
    assert rc == 0 and report["reason"] == "stopped by launcher" and report["recorded"][m.key("st", "heli/pose")] == 10
    check_file(str(tmp_path / "out" / "run.mcap"))

    os.unlink(tmp_path / "out" / "run.mcap")
    proc = start_logger(tmp_path, mesh, "tm")
    try:
        async def wait_ready():  # then the logger is in its barrier, file open, SIGTERM handler installed
            async with Node(build_config(mesh["test"].listen, mesh["test"].connect), name="t") as node:
                ctl = node.subscribe(m.key("tm", "ctl/logger"))
                assert await ctl.recv_timeout(15.0) is not None

        asyncio.run(wait_ready())
        proc.send_signal(signal.SIGTERM)
        rc, _, err = finish(proc)
    finally:
        proc.kill()
    assert rc == 143, err
    check_file(str(tmp_path / "out" / "run.mcap"))
