"""The mesh of real processes (peer mode, unix sockets, no router): end to end, equal to the in-process loop,
deterministic, robust to garbage, clean on failure, and at 1x in wall mode."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from services.inprocess import run as run_inprocess
from services.logger.reader import iter_records
from services.mesh_run import MeshError, run_mesh
from services.options import build

LOSSY = {"delay": 0.1, "jitter": 0.05, "loss": 5.0, "duplicate": 2.0, "up": {"delay": 0.2}}


def launch(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "services.launch", *args], capture_output=True, text=True,
                          timeout=timeout)


def processes_mentioning(text: str) -> list[int]:
    pids = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if text.encode() in f.read():
                    pids.append(int(pid))
        except OSError:
            pass
    return pids


def data_stream(path: str) -> dict:
    """Per key (without the run id), every record as (log_time, publish_time, seq, payload), in log-time order;
    the control plane (ctl/**) carries wall-clock progress and is left out."""
    out = {}
    for topic, log_ns, pub_ns, seq, data in iter_records(path):
        if not topic.startswith("rotorlink/"):  # the live view's /view/* channels
            continue
        suffix = topic.split("/", 2)[2]
        if not suffix.startswith("ctl/"):
            out.setdefault(suffix, []).append((log_ns, pub_ns, seq, bytes(data)))
    return {k: sorted(v) for k, v in out.items()}


@pytest.mark.parametrize("scenario", ["step", "circle"])
def test_end_to_end_short_runs(tmp_path, scenario):
    out = tmp_path / scenario
    proc = launch(scenario, "--duration", "3", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "mesh" and summary["clock"] == "sim" and summary["sim_s"] == pytest.approx(3.0)
    ref, _ = run_inprocess(build({"scenario": scenario, "duration": 3.0}))
    assert summary["error_cm"] == ref["error_cm"]  # the flight's outcome: the reference's, to the last bit
    assert (out / "run.mcap").stat().st_size > 0
    assert not processes_mentioning(str(out))


@pytest.fixture(scope="module")
def lossy_runs(tmp_path_factory):
    tree = {"scenario": "circle", "controller": "rct", "duration": 12.0, "seed": 3, "link": LOSSY}
    runs = []
    # Forked from the fork server (sim clock's default) with the aircraft in one process, then exec'd one process
    # per service: the tests below hold both equal to the in-process loop and their streams equal to each other.
    for i, (spawn, procs) in enumerate((("auto", "aircraft"), ("exec", "separate"))):
        out = str(tmp_path_factory.mktemp(f"mesh{i}"))
        summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out, "spawn": spawn, "processes": procs}),
                                   out, quiet=True)
        runs.append((out, summary, series))
    assert [set(s["spawn"].values()) for _, s, _ in runs] == [{"fork"}, {"exec"}]
    assert runs[0][1]["processes"]["aircraft"] == ["onboard", "plant"] and "aircraft" not in runs[1][1]["processes"]
    return tree, runs


def test_mesh_equals_in_process_to_1e_9(lossy_runs):
    tree, runs = lossy_runs
    ref_summary, ref = run_inprocess(build(tree))
    for _, summary, series in runs:
        for name in ("x", "y", "z", "vx", "vy", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
            assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
        assert summary["link"] == ref_summary["link"]  # same losses, duplicates and delays
    assert ref_summary["link"]["up"]["dropped"] > 0 and ref_summary["link"]["down"]["duplicated"] > 0


def test_two_runs_with_one_seed_give_identical_message_streams(lossy_runs):  # one forked and composed, one not
    _, runs = lossy_runs
    a, b = (data_stream(os.path.join(out, "run.mcap")) for out, _, _ in runs)
    assert set(a) >= {"heli/pose", "heli/cmd", "air/gps", "ground/gps", "ground/ref", "air/ref", "air/ref/lost"}
    assert a == b
    # and every message the services published was recorded
    for out, summary, _ in runs:
        for service in ("plant", "onboard", "ground"):
            for key, n in summary["services"][service]["published"].items():
                assert sum(1 for _ in iter_records(os.path.join(out, "run.mcap"), topics=[key])) == n, key


GARBAGE = [b"\x00\xff\x10garbage", b'{"type":"pose","x":1.0,', b'{"type":"cmd","lat":"left"}', b"[]", b""]


def test_garbage_on_every_key_is_dropped_and_counted(tmp_path):
    out = str(tmp_path)
    # 60 s: long enough (a couple of seconds of wall time) that the garbage arrives while the services fly.
    # PD: the garbage is aimed at the services' inputs, not at the compensator; PD's ground starts without torch.
    tree = {"scenario": "step", "duration": 60.0, "mode": "mesh", "out": out, "controller": "pd"}
    ref_summary, ref = run_inprocess(build({**tree, "mode": "in-process"}))
    result = {}
    runner = threading.Thread(target=lambda: result.update(r=run_mesh(build(tree), out, True, run_id="junk",
                                                                            secure=False)))  # an open mesh
    runner.start()
    socks = os.path.join(out, "sock")
    keys = ["heli/pose", "heli/cmd", "air/gps", "ground/gps", "ground/ref", "air/ref", "air/ref/lost",
            "ctl/plant", "link/up/stats"]
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(os.listdir(socks) if os.path.isdir(socks) else []) < 5:
        time.sleep(0.05)
    endpoints = [f"unixsock-stream/{os.path.join(socks, s)}" for s in sorted(os.listdir(socks))]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
    with zenoh.open(cfg) as session:
        pubs = [session.declare_publisher(f"rotorlink/junk/{k}") for k in keys]
        while runner.is_alive() and not os.path.exists(os.path.join(out, "plant.npy")):
            for pub in pubs:
                for g in GARBAGE:
                    pub.put(g, attachment=(123).to_bytes(8, "little"))
                pub.put(b'{"type":"pose"}')  # no attachment
            time.sleep(0.05)
    runner.join(120)
    summary, series = result["r"]
    bad = {s: summary["services"][s]["bad"] for s in ("plant", "onboard", "ground")}
    assert sum(bad["plant"].values()) > 0 and sum(bad["onboard"].values()) > 0 and sum(bad["ground"].values()) > 0
    assert np.max(np.abs(series["x"] - ref["x"])) <= 1e-9  # the run itself was not disturbed


def interrupt_a_run(out: str, module: str | None, clock: str = "sim", flushes: int = 1):
    """Start a long circle on the mesh, wait until `module`'s process (or every process) is up and the logger
    has flushed `flushes` times (it flies), then at once SIGKILL that service (or SIGINT the launcher); returns
    (exit code, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "services.launch", "circle", "--out", out, "--quiet",
                             "--clock", clock, "--duration", "1200"],  # in sim clock ~15 s: still flying when hit
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        deadline = time.monotonic() + 60
        victims = []
        while time.monotonic() < deadline and not victims:
            pids = processes_mentioning(out)
            if module:
                victims = [p for p in pids if _is_service(p, module)]
            elif len(pids) >= 1 + len(_processes(clock)):  # the launcher and the services' processes
                victims = pids
            time.sleep(0.2)
        log = os.path.join(out, "run.mcap")
        size = 20_000  # past the header: the first chunk (start-up is slow on a loaded machine)
        for _ in range(flushes):  # the logger flushes once a second of wall time
            while time.monotonic() < deadline and (not os.path.exists(log) or os.path.getsize(log) < size):
                time.sleep(0.05)
            size = os.path.getsize(log) + 1 if os.path.exists(log) else size
        if module:
            os.kill(victims[0], signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    time.sleep(0.5)
    return proc.returncode, err


def _is_service(pid: int, module: str) -> bool:
    """The process of `module` (services.<name>), its own or the composed one that hosts it (docs/mesh.md)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().decode(errors="replace").split("\0")
    except OSError:
        return False
    if "services.mesh.host" in argv and "--members" in argv:
        return module.rsplit(".", 1)[-1] in argv[argv.index("--members") + 1].split(",")
    return module in argv


def _processes(clock: str) -> list:
    from services import processes
    from services.mesh_run import service_names

    names = service_names(True)
    return processes.layout(names, build({"scenario": "circle", "mode": "mesh", "clock": clock}).process_groups(names))


def test_a_killed_service_stops_the_run_with_a_clear_error(tmp_path):
    out = str(tmp_path / "killed")
    code, err = interrupt_a_run(out, "services.onboard")
    assert code != 0
    assert "onboard" in err and "SIGKILL" in err and "Traceback" not in err.split("last stderr")[0]
    assert not processes_mentioning(out)


@pytest.mark.parametrize("clock", ["sim", "wall"])
def test_ctrl_c_stops_every_service_at_once(tmp_path, clock):
    out = str(tmp_path / "interrupted")
    code, err = interrupt_a_run(out, None, clock)
    assert code == 130 and "interrupted" in err
    assert not processes_mentioning(out)
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["status"] == "interrupted"
    assert summary["stopped_by_sigkill"] == []  # each service ended on SIGTERM, none waited for the grace period
    assert not os.path.exists(os.path.join(out, "sock"))  # sockets and their lock files removed


@pytest.mark.wall
def test_wall_mode_flies_a_short_step_at_1x_as_the_sim_clock_does(tmp_path):
    out = tmp_path / "wall"
    proc = launch("step", "--clock", "wall", "--duration", "8", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "wall" and summary["sim_s"] == pytest.approx(8.0) and 8.0 <= summary["wall_s"]
    ref, _ = run_inprocess(build({"scenario": "step", "duration": 8.0}))
    for axis in "xy":  # the outcome, not only the run time (open loop once gave metres)
        assert summary["error_cm"][axis]["max"] <= 1.25 * ref["error_cm"][axis]["max"] + 0.5
    assert summary["error_cm"]["x"]["max"] < 5.0  # it flew: hover held while the ramp began


def test_a_bad_option_fails_before_any_process_starts(tmp_path):
    proc = launch("circle", "--out", str(tmp_path / "x"), "--set", "link.up.loss=150")
    assert proc.returncode == 2 and "loss" in proc.stderr and "Traceback" not in proc.stderr
    with pytest.raises(MeshError):
        run_mesh(build({"scenario": "step", "duration": 1.0, "mode": "mesh",
                        "plant": {"m": 40.0}}), str(tmp_path / "y"), quiet=True)


def test_metrics_from_the_mcap_equal_the_summary(lossy_runs, tmp_path):
    from services.analysis.__main__ import report

    for out, summary, _ in lossy_runs[1]:
        m = report(os.path.join(out, "run.mcap"), str(tmp_path / os.path.basename(out)), figures=False)
        for axis in "xy":
            for stat in ("rms", "max"):
                assert m["error_cm"][axis][stat] == pytest.approx(summary["error_cm"][axis][stat], abs=1e-9)
        assert m["sim_s"] == pytest.approx(summary["sim_s"]) and m["controller"] == "rct"


def test_options_from_toml_files(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text('controller = "rct"\nseed = 4\nduration = 2.0\n[rct]\nhidden = 6\n')
    link = tmp_path / "link.toml"
    link.write_text('delay = 0.06\n[up]\nloss = 10.0\n')
    out = tmp_path / "toml"
    proc = launch("step", "--config", str(cfg), "--link-config", str(link), "--in-process", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    o = s["options"]
    assert (s["controller"], s["seed"], o["rct"]["hidden"]) == ("rct", 4, 6)
    assert o["link"]["up"]["loss"] == 10.0 and o["link"]["down"]["loss"] == 0.0 and s["delay_s"] == 0.06
    bad = tmp_path / "bad.toml"
    bad.write_text("[rct]\nhiden = 6\n")
    proc = launch("step", "--config", str(bad), "--in-process", "--out", str(tmp_path / "bad"))
    assert proc.returncode == 2 and "hiden" in proc.stderr


def test_a_logger_killed_mid_run_leaves_a_recoverable_file(tmp_path):
    from services.logger.tools import recover

    out = str(tmp_path / "kill9")
    code, err = interrupt_a_run(out, "services.logger", flushes=2)  # two chunks: recovery crosses one
    assert code != 0 and "logger" in err
    fixed = str(tmp_path / "fixed.mcap")
    report = recover(os.path.join(out, "run.mcap"), fixed, out=open(os.devnull, "w"))
    poses = [seq for topic, _, _, seq, _ in iter_records(fixed) if topic.endswith("/heli/pose")]
    assert poses == list(range(len(poses))) and len(poses) > 100  # an unbroken run from the start
    assert sum(report["counts"].values()) > 2 * len(poses)  # commands and the rest came back too
