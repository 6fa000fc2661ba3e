"""A disk that fills during the flight (--out on a small tmpfs, made and removed here): the flight completes as it
would have, summary.json exists and says "disk full", and so does one line on stderr (docs/errors.md)."""
import json
import os
import subprocess
import sys

import pytest

from services.inprocess import run as run_inprocess
from services.options import build

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FREE_KB = 64  # left on the 2 MB tmpfs: the run dir's small files fit, the log fills the rest within a second


@pytest.fixture
def full_disk(tmp_path):
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (mount needs root)")
    try:
        with open(mnt / "filler", "wb") as f:
            f.write(bytes(2048 * 1024 - FREE_KB * 1024))
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def fly(out, *args):
    r = subprocess.run([sys.executable, "-m", "services.launch", "circle", "--controller", "rct", "--quiet",
                        "--out", str(out), *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
    return r.returncode, r.stderr, json.loads((out / "summary.json").read_text())


def said_disk_full(code, err, summary):
    """The run's own verdict: exit 3, one "disk full" line on stderr and in the summary, no traceback."""
    assert code == 3, err
    assert "Traceback" not in err
    assert [ln for ln in err.splitlines() if ln.startswith("error: ")] == [
        ln for ln in err.splitlines() if ln.startswith("error: disk full")] != []
    assert summary["disk_full"] is True and any("disk full" in p for p in summary["problems"])
    assert any(f["source"] == "logger" and f["what"] == "recording stopped: disk full" for f in summary["faults"])


def test_sim_clock_the_flight_is_the_reference_flight(full_disk):
    code, err, summary = fly(full_disk / "run", "--duration", "6")
    said_disk_full(code, err, summary)
    assert summary["status"] == "completed"
    ref, _ = run_inprocess(build({"scenario": "circle", "controller": "rct", "duration": 6.0}))
    for axis in "xy":  # the disk changed nothing in the flight: mesh equals in-process
        for m in ("rms", "max"):
            assert summary["error_cm"][axis][m] == pytest.approx(ref["error_cm"][axis][m], abs=1e-7)
    stopped = next(f["t"] for f in summary["faults"] if f["source"] == "logger")
    assert 0.0 < stopped <= 6.0  # when the log ends, not "t = 0"


@pytest.mark.wall
def test_wall_clock_the_flight_completes_and_the_ground_reports_its_checkpoint(full_disk):
    code, err, summary = fly(full_disk / "run", "--duration", "5", "--clock", "wall")
    said_disk_full(code, err, summary)
    assert summary["status"] == "completed" and summary["respawns"] == {}  # nobody died of it
    assert any(f["source"] == "ground" and "checkpoint save failed (disk full" in f["what"]
               for f in summary["faults"])
    ref, _ = run_inprocess(build({"scenario": "circle", "controller": "rct", "duration": 5.0}))
    assert all(summary["error_cm"][a]["max"] <= 1.25 * ref["error_cm"][a]["max"] + 0.5 for a in "xy")
