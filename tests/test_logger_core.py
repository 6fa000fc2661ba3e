"""Logger core: recorder round trip, schemas, Foxglove pose, metadata, crash recovery and CLI errors (< 30 s)."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from services import messages as m
from services.logger import reader, tools
from services.logger.recorder import Recorder, run_metadata

ROOT = Path(__file__).resolve().parents[1]
RUN = "t1"
KEYS = {s: m.key(RUN, s) for s in ("heli/pose", "heli/cmd", "air/gps", "ground/gps", "ground/ref", "link/up/stats")}
UNKNOWN_KEY = "rotorlink/t1/something/else"
POSE_FOX = KEYS["heli/pose"] + "/foxglove"


def _msg(suffix: str, tick: int, rng) -> m._Msg:
    t, v = tick * 20_000_000, rng.normal(size=12).tolist()
    if suffix == "heli/pose":
        return m.Pose(stamp_ns=t, seq=tick, x=v[0], y=v[1], z=v[2], u=v[3], v=v[4], w=v[5],
                      phi=v[6], theta=v[7] * 0.5, psi=v[8] * 3, p=v[9], q=v[10], r=v[11])
    if suffix == "heli/cmd":
        return m.Cmd(stamp_ns=t, seq=tick, lat=v[0], lon=v[1], col=v[2], ped=v[3])
    if suffix.endswith("gps"):
        return m.Gps(stamp_ns=t, seq=tick, x=v[0], y=v[1], z=v[2], vx=v[3], vy=v[4], vz=v[5])
    if suffix == "ground/ref":
        return m.Ref(stamp_ns=t, seq=tick, x_d=v[0], y_d=v[1], z_d=v[2], vx_d=v[3], vy_d=v[4])
    return m.LinkStats(stamp_ns=t, seq=tick, direction="up", sent=tick, delivered=tick, dropped=0, duplicated=0,
                       reordered=0, mean_delay_s=0.1, hist_edges_s=[0.0, 0.1], hist_counts=[tick])


def _write(path: Path, ticks: int = 600, chunk_size: int = 1 << 20, **kw):
    """Record `ticks` ticks on every key (+ an unknown key); return the list of what was recorded."""
    rng = np.random.default_rng(1)
    sent = []
    rec = Recorder(path, {"run": run_metadata({"scenario": "circle", "seed": 7, "link": {"up_delay_s": 0.1}})},
                   chunk_size=chunk_size, **kw)
    for tick in range(ticks):
        for j, (suffix, key) in enumerate(KEYS.items()):
            data = m.encode(_msg(suffix, tick, rng))
            log, pub = tick * 20_000_000 + j * 1000, tick * 20_000_000
            rec.record(key, data, log, pub, tick)
            sent.append((key, log, pub, tick, data))
        if tick % 50 == 0:
            data = b'{"anything": [1, 2, 3]}'
            rec.record(UNKNOWN_KEY, data, tick * 20_000_000 + 9000, tick * 20_000_000, tick)
            sent.append((UNKNOWN_KEY, tick * 20_000_000 + 9000, tick * 20_000_000, tick, data))
    rec.close()
    return rec, sent


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "good.mcap"
    rec, sent = _write(path)
    return path, rec, sent


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.logger", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


# --- round trip ------------------------------------------------------------------------------------------------
def test_counts_per_channel(good):
    path, rec, sent = good
    expected = {}
    for key, *_ in sent:
        expected[key] = expected.get(key, 0) + 1
    expected[POSE_FOX] = expected[KEYS["heli/pose"]]
    assert rec.counts == expected
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert by_topic == expected


def test_payloads_byte_identical_with_times_and_sequence(good):
    path, _, sent = good
    got = [r for r in reader.iter_records(path) if r[0] != POSE_FOX]
    assert sorted(got, key=lambda r: (r[1], r[0])) == sorted(sent, key=lambda r: (r[1], r[0]))
    assert [r[1] for r in got] == sorted(r[1] for r in got)  # log-time order


def test_iter_records_filters(good):
    path, _, sent = good
    lo, hi = 100 * 20_000_000, 200 * 20_000_000
    got = list(reader.iter_records(path, topics=[KEYS["heli/cmd"]], start_ns=lo, end_ns=hi))
    want = [s for s in sent if s[0] == KEYS["heli/cmd"] and lo <= s[1] < hi]
    assert got == want and len(got) == 100


def test_out_of_order_log_times_come_back_sorted(tmp_path):
    path = tmp_path / "ooo.mcap"
    times = [5, 1, 4, 2, 3]
    with Recorder(path, {}, chunk_size=64) as rec:
        for i, t in enumerate(times):
            rec.record(KEYS["heli/cmd"], m.encode(m.Cmd(stamp_ns=t, seq=i, lat=0, lon=0, col=0, ped=0)), t, t, i)
    assert [r[1] for r in reader.iter_records(path)] == sorted(times)


def test_metadata_reads_back(good):
    path, _, _ = good
    meta = reader.read_metadata(path)["run"]
    assert meta["scenario"] == "circle" and meta["seed"] == "7"
    assert json.loads(meta["link"]) == {"up_delay_s": 0.1}
    assert meta["version"] and meta["git_revision"]


def test_run_metadata_never_fails(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")  # no git
    out = run_metadata({"a": 1, "b": "x", "c": [1, 2], "d": object()})
    assert out["a"] == "1" and out["b"] == "x" and out["c"] == "[1, 2]"
    assert out["git_revision"] == "unknown" and "version" in out
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in out.items())


def test_load_series_decodes(good):
    path, _, sent = good
    series = reader.load_series(path)
    poses = series[KEYS["heli/pose"]]
    assert all(isinstance(p, m.Pose) for p in poses) and [p.seq for p in poses] == list(range(600))
    assert isinstance(series[KEYS["link/up/stats"]][0], m.LinkStats)
    assert series[UNKNOWN_KEY][0] == {"anything": [1, 2, 3]}


# --- schemas ---------------------------------------------------------------------------------------------------
_TYPES = {"object": dict, "array": list, "string": str, "integer": int, "number": (int, float), "boolean": bool,
          "null": type(None)}


def _check_schema(schema) -> None:
    """Structural JSON Schema check (jsonschema is not a project dependency)."""
    assert isinstance(schema, dict)
    t = schema.get("type")
    if t is not None:
        for name in ([t] if isinstance(t, str) else t):
            assert name in _TYPES, name
    for sub in schema.get("properties", {}).values():
        _check_schema(sub)
    if "items" in schema:
        _check_schema(schema["items"])
    props = schema.get("properties", {})
    assert all(r in props for r in schema.get("required", []))


def _validate(value, schema) -> None:
    """Minimal validator for the keywords our schemas use (type, properties, required, items, min/max)."""
    t = schema.get("type")
    if t is not None:
        names = [t] if isinstance(t, str) else t
        assert any(isinstance(value, _TYPES[n]) and not (n in ("integer", "number") and isinstance(value, bool))
                   for n in names), (value, t)
    if isinstance(value, dict):
        for r in schema.get("required", []):
            assert r in value, r
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                _validate(value[k], sub)
    if isinstance(value, list) and "items" in schema:
        for v in value:
            _validate(v, schema["items"])
    if "minimum" in schema:
        assert value >= schema["minimum"]
    if "maximum" in schema:
        assert value <= schema["maximum"]


def test_channel_schemas_are_json_schema_and_validate_payloads(good):
    path, _, _ = good
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        names = {s.name for s in summary.schemas.values()}
        assert names == {"rotorlink.Pose", "rotorlink.Cmd", "rotorlink.Gps", "rotorlink.Ref",
                         "rotorlink.LinkStats", "rotorlink.unknown", "foxglove.PoseInFrame"}  # one per kind
        for ch in summary.channels.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
        seen = set()
        for schema, channel, msg in r.iter_messages(log_time_order=False):
            doc = json.loads(schema.data)
            if schema.id not in seen:
                _check_schema(doc)
                seen.add(schema.id)
            _validate(json.loads(msg.data), doc)
    try:  # stronger check when the optional jsonschema package happens to be installed
        import jsonschema
    except ImportError:
        return
    for s in summary.schemas.values():
        jsonschema.Draft202012Validator.check_schema(json.loads(s.data))


def _rot_zyx(phi, theta, psi):
    cx, sx, cy, sy, cz, sz = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def _quat_matrix(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_pose_in_frame_channel_decodes(good):
    path, _, _ = good
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    fox = [c for c in summary.channels.values() if c.topic == POSE_FOX]
    assert len(fox) == 1 and summary.schemas[fox[0].schema_id].name == "foxglove.PoseInFrame"
    poses = list(reader.iter_records(path, topics=[KEYS["heli/pose"]]))
    derived = list(reader.iter_records(path, topics=[POSE_FOX]))
    assert len(poses) == len(derived) == 600
    for (_, lt, pt, seq, raw), (_, lt2, pt2, seq2, dj) in zip(poses, derived):
        assert (lt, pt, seq) == (lt2, pt2, seq2)
        p, d = m.decode("pose", raw), json.loads(dj)
        assert d["frame_id"] == "world"
        assert d["timestamp"]["sec"] * 1_000_000_000 + d["timestamp"]["nsec"] == p.stamp_ns
        assert d["pose"]["position"] == {"x": p.x, "y": p.y, "z": p.z}
        q = d["pose"]["orientation"]
        assert math.isclose(math.hypot(q["x"], q["y"], q["z"], q["w"]), 1.0, abs_tol=1e-12)
        np.testing.assert_allclose(_quat_matrix(q["x"], q["y"], q["z"], q["w"]),
                                   _rot_zyx(p.phi, p.theta, p.psi), atol=1e-12)


def test_bad_pose_payload_is_kept_raw(tmp_path):
    path = tmp_path / "bad.mcap"
    with Recorder(path, {}) as rec:
        rec.record(KEYS["heli/pose"], b'{"not": "a pose"}', 1, 1, 0)
    assert rec.counts == {KEYS["heli/pose"]: 1, POSE_FOX: 0} and rec.derive_errors == 1
    assert list(reader.iter_records(path)) == [(KEYS["heli/pose"], 1, 1, 0, b'{"not": "a pose"}')]


def test_flush_if_due_period():
    class FakeWriter:
        flushes = 0

        def flush(self):
            FakeWriter.flushes += 1

    rec = Recorder.__new__(Recorder)
    rec._writer, rec._flush_period, rec._last_flush = FakeWriter(), 1.0, None
    assert [rec.flush_if_due(t) for t in (10.0, 10.5, 10.99, 11.0, 11.5, 12.2)] == [
        False, False, False, True, False, True]
    assert FakeWriter.flushes == 2


# --- crash recovery --------------------------------------------------------------------------------------------
CHILD = textwrap.dedent("""
    import sys, time
    from services import messages as m
    from services.logger.recorder import Recorder
    rec = Recorder(sys.argv[1], {"run": {"scenario": "kill"}}, chunk_size=1 << 30)  # only flushes close chunks
    key = m.key("k", "heli/cmd")
    i, t0, said = 0, time.monotonic(), False
    while True:
        now = time.time_ns()
        rec.record(key, m.encode(m.Cmd(stamp_ns=now, seq=i, lat=0.1, lon=0.2, col=0.3, ped=0.4)), now, now, i)
        i += 1
        if rec.flush_if_due(time.monotonic()) and not said:
            print("flushed", flush=True); said = True
        time.sleep(max(0.0, t0 + i / 2000 - time.monotonic()))  # steady 2000 msg/s
""")


def test_sigkill_then_recover(tmp_path):
    raw, out = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(raw)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "flushed"
        time.sleep(2.7)  # two flushes after the first: >= 2000 records even when a loaded machine slows the writer
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL

    r = _cli("info", str(raw))
    assert r.returncode == 2 and "recover" in r.stderr and str(raw) in r.stderr and "Traceback" not in r.stderr
    with pytest.raises(reader.LogFileError, match="unfinished"):
        list(reader.iter_records(raw))

    report = tools.recover(str(raw), str(out), out=open(os.devnull, "w"))
    recs = list(reader.iter_records(out))
    assert recs and [r[3] for r in recs] == list(range(len(recs)))  # a contiguous prefix, nothing out of place
    assert report["counts"] == {m.key("k", "heli/cmd"): len(recs)}
    assert report["last_log_time_ns"] == recs[-1][1]
    assert kill_ns - recs[-1][1] <= 1.0e9 + 0.3e9  # lost at most the last flush period (+ scheduling slack)
    assert len(recs) >= 2000  # more than 1 s of data survived
    assert reader.read_metadata(out)["run"] == {"scenario": "kill"}
    assert _cli("info", str(out)).returncode == 0


def test_recover_file_cut_mid_chunk(tmp_path):
    path, cut, out = tmp_path / "many.mcap", tmp_path / "cut.mcap", tmp_path / "rec.mcap"
    _write(path, ticks=300, chunk_size=4096)
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # lands inside some chunk (or its indexes)
    report = tools.recover(str(cut), str(out), out=open(os.devnull, "w"))
    assert not report["finished"] and report["lost_bytes"] > 0 and report["chunks"] > 3
    recs = list(reader.iter_records(out))
    full = list(reader.iter_records(path))
    n = sum(report["counts"].values())
    assert len(recs) == n and 0 < n < len(full)
    assert sorted(recs, key=lambda r: (r[1], r[0])) == sorted(full, key=lambda r: (r[1], r[0]))[:n]
    assert "run" in reader.read_metadata(out)

    r = _cli("recover", str(cut), str(tmp_path / "rec2.mcap"))
    assert r.returncode == 0 and "lost:" in r.stdout and "trailing bytes" in r.stdout


# --- CLI -------------------------------------------------------------------------------------------------------
def test_info_on_good_file(good):
    path, rec, _ = good
    r = _cli("info", str(path))
    assert r.returncode == 0, r.stderr
    for topic, n in rec.counts.items():
        assert any(line.split()[0] == topic and line.split()[-1] == str(n) for line in r.stdout.splitlines())
    assert "scenario = circle" in r.stdout and "rotorlink.Pose" in r.stdout and "foxglove.PoseInFrame" in r.stdout
    assert "0.000 s .. 11.980 s" in r.stdout


@pytest.mark.parametrize("kind", ["truncated", "random", "empty", "missing"])
def test_clear_errors(tmp_path, good, kind):
    path = tmp_path / f"{kind}.mcap"
    if kind == "truncated":
        data = good[0].read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "empty":
        path.write_bytes(b"")
    for args in (["info", str(path)], ["recover", str(path), str(tmp_path / "out.mcap")]):
        if kind == "truncated" and args[0] == "recover":
            continue  # a truncated file is recoverable: covered above
        r = _cli(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert str(path) in r.stderr and r.stderr.startswith("error:") and "Traceback" not in r.stderr
    with pytest.raises(reader.LogFileError, match=str(path)):
        list(reader.iter_records(path))
    with pytest.raises(reader.LogFileError):
        reader.load_series(path)


def test_cli_usage_lists_commands():
    r = _cli("--help")
    assert r.returncode == 0 and "info" in r.stdout and "recover" in r.stdout
