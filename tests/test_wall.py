"""Wall clock (1x): the flight equals the sim-clock flight of the same options, and it survives losing the ground
or the logger (docs/faults.md). Each test flies real time: 20-40 s."""
import json
import os
import resource
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from services.inprocess import run as run_inprocess
from services.logger.reader import iter_records
from services.options import build

from test_mesh import processes_mentioning

pytestmark = pytest.mark.wall

PD_BAND_CM = (20.0, 15.0)


def tolerance_ok(wall: dict, sim: dict) -> bool:
    """Issue 8's agreement of a wall-clock and a sim-clock flight: max error per axis within 1.25 x sim + 0.5 cm."""
    return all(wall[a]["max"] <= 1.25 * sim[a]["max"] + 0.5 for a in "xy")


def fly(out, controller: str, duration: float, victim: str | None = None, at: float = 0.0):
    """A wall-clock circle; with `victim`, SIGKILL that service once the run's time passes `at` s.
    Returns (exit code, stderr, summary or None)."""
    cmd = [sys.executable, "-m", "services.launch", "circle", "--clock", "wall", "--controller", controller,
           "--duration", str(duration), "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        if victim:
            deadline = time.monotonic() + duration + 60
            while time.monotonic() < deadline and proc.poll() is None:
                times = [float(m.group(1)) for ln in list(lines) if (m := re.search(r"t =\s+([\d.]+) /", ln))]
                if times and times[-1] >= at:
                    pids = [p for p in processes_mentioning(str(out)) if _is(p, f"services.{victim}")]
                    os.kill(pids[0], signal.SIGKILL)
                    break
                time.sleep(0.1)
        proc.wait(timeout=duration + 120)
    finally:
        proc.kill()
    reader.join(5)
    path = os.path.join(out, "summary.json")
    summary = json.load(open(path)) if os.path.exists(path) else None
    return proc.returncode, "".join(lines), summary


def _is(pid: int, module: str) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return module.encode() in f.read().split(b"\0")
    except OSError:
        return False


def _rtprio_limit() -> int:
    soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    return 99 if soft == resource.RLIM_INFINITY else soft


def sim_run(controller: str, duration: float):
    return run_inprocess(build({"scenario": "circle", "controller": controller, "duration": duration}))


EQUAL_S = 20.0  # the sim-clock circle's max errors, PD's and RCT's, are those of 30 s and more by then


@pytest.mark.parametrize("controller", ["pd", "rct"])
def test_a_wall_clock_flight_equals_the_sim_clock_flight(tmp_path, controller):
    code, err, summary = fly(tmp_path / controller, controller, EQUAL_S)
    assert code == 0, err[-3000:]
    ref, _ = sim_run(controller, EQUAL_S)
    assert tolerance_ok(summary["error_cm"], ref["error_cm"]), (summary["error_cm"], ref["error_cm"])
    assert summary["faults"] == [] and summary["status"] == "completed"
    misses = {s: summary["services"][s]["deadline_misses"] for s in ("plant", "onboard", "ground")}
    ticks = round(EQUAL_S / 0.02)
    assert all(isinstance(n, int) and 0 <= n <= ticks for n in misses.values())  # counted (load-dependent)
    # The aircraft's flight loop at real-time priority where the scheduler allows it (make test beside CPU work)
    got = {s: summary["services"][s].get("priority") for s in ("plant", "onboard")}
    if os.geteuid() == 0 or _rtprio_limit() >= 10:
        assert got == {"plant": "fifo 10", "onboard": "fifo 10"}
    else:  # CAP_SYS_NICE alone also allows it
        assert set(got.values()) <= {"fifo 10", "nice -10", "none"}
    assert "priority" not in summary["services"]["ground"]


def test_the_flight_survives_the_ground_killed_and_resumes_its_learning(tmp_path):
    code, err, summary = fly(tmp_path / "kill-ground", "rct", 40.0, victim="ground", at=12.0)
    assert code == 0, err[-3000:]
    faults = summary["faults"]
    assert any(f["source"] == "ground" and "SIGKILL" in f["what"] for f in faults)
    assert any(f["source"] == "ground" and "restored from its checkpoint" in f["what"] for f in faults)
    assert any(f["source"] == "down link" and "failsafe" in f["what"] for f in faults)
    assert summary["respawns"] == {"ground": 1}
    e = summary["error_cm"]
    assert e["x"]["max"] <= PD_BAND_CM[0] and e["y"]["max"] <= PD_BAND_CM[1]
    series = np.load(tmp_path / "kill-ground" / "timeseries.npz")
    _, ref = sim_run("rct", 40.0)
    last = series["t"] >= 30.0
    for axis in "xy":  # the respawned ground restored its weights: back on the fault-free flight
        assert np.max(np.abs(series[axis][last] - ref[axis][last])) <= 0.02


def test_the_flight_survives_the_logger_killed(tmp_path):
    from services.logger.tools import recover

    out = tmp_path / "kill-logger"
    code, err, summary = fly(out, "pd", 20.0, victim="logger", at=6.0)
    assert code == 0, err[-3000:]
    ref, _ = sim_run("pd", 20.0)
    assert tolerance_ok(summary["error_cm"], ref["error_cm"])  # the flight did not notice
    assert summary["log_segments"] == ["run.mcap", "run.1.mcap"]
    assert any(f["source"] == "logger" and "SIGKILL" in f["what"] for f in summary["faults"])
    report = recover(str(out / "run.mcap"), str(tmp_path / "fixed.mcap"), out=open(os.devnull, "w"))
    poses = [seq for topic, _, _, seq, _ in iter_records(str(tmp_path / "fixed.mcap"))
             if topic.endswith("/heli/pose")]
    assert poses == list(range(len(poses))) and len(poses) >= 100 and sum(report["counts"].values()) > len(poses)
    later = [seq for topic, _, _, seq, _ in iter_records(str(out / "run.1.mcap")) if topic.endswith("/heli/pose")]
    assert later and later[-1] == 999  # the new segment records to the end of the flight
