"""The ground's checkpoint is checked before it is flown: a bad one is rejected, named, and the ground keeps a new
network; a save that cannot happen is a fault text, never an exception (services/ground/checkpoint.py)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from services.compose import make_ground
from services.ground import checkpoint
from services.options import build

from test_mesh import processes_mentioning
from test_wall import PD_BAND_CM, _is

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = "rtest"


def ground():
    return make_ground(build({"scenario": "circle", "controller": "rct"}))


@pytest.fixture(scope="module")
def trained():
    """A ground whose network and counters differ from a new one's."""
    g = ground()
    with torch.no_grad():
        for w in g.rct.state_dict().values():
            w.add_(0.25)
    g.rct.calls, g.rct.updates, g.fixes_used = 40, 30, 41
    g.cn, g.cn_dot = (0.01, -0.02), (0.001, 0.0)
    return g


def weights(g):
    return {k: v.clone() for k, v in g.rct.state_dict().items()}


def test_a_good_checkpoint_restores_the_trained_state(trained, tmp_path):
    checkpoint.save(str(tmp_path), trained, RUN)
    g = ground()
    assert checkpoint.restore(str(tmp_path), g, RUN) == "restored"
    assert all(torch.equal(a, b) for a, b in zip(weights(g).values(), weights(trained).values()))
    assert (g.rct.calls, g.rct.updates, g.fixes_used, g.cn, g.cn_dot) == (40, 30, 41, (0.01, -0.02), (0.001, 0.0))


def test_no_file_is_no_checkpoint(tmp_path):
    assert checkpoint.restore(str(tmp_path), ground(), RUN) == "none"


def _state(trained, **changes):
    state = checkpoint.state_of(trained, RUN)
    state.update(changes)
    return state


BAD = {  # name -> (how the file is made from the trained ground's state, a piece of the reason)
    "nan compensation": (lambda t, p: torch.save(_state(t, cn=(float("nan"), float("nan"))), p), "cn = (nan"),
    "nan weights": (lambda t, p: torch.save(_state(t, weights={k: v * float("nan") for k, v in
                                                               t.rct.state_dict().items()}), p), "not finite"),
    "wrong shapes": (lambda t, p: torch.save(_state(t, weights={k: torch.zeros(3, 1) for k in
                                                                t.rct.state_dict()}), p), "shape"),
    "missing weights": (lambda t, p: torch.save(_state(t, weights={}), p), "weights"),
    "random bytes": (lambda t, p: open(p, "wb").write(os.urandom(4096)), "unreadable"),
    "empty file": (lambda t, p: open(p, "wb").close(), "unreadable"),
    "a directory": (lambda t, p: os.mkdir(p), "is a directory"),
    "another run": (lambda t, p: torch.save(_state(t, run="rother"), p), "from run 'rother'"),
    "another version": (lambda t, p: torch.save(_state(t, version=0), p), "version 0"),
    "negative counter": (lambda t, p: torch.save(_state(t, calls=-1), p), "calls = -1"),
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_checkpoint_is_rejected_named_and_the_network_stays_new(case, trained, tmp_path):
    make, reason = BAD[case]
    make(trained, str(tmp_path / checkpoint.FILE))
    g = ground()
    fresh = weights(g)
    outcome = checkpoint.restore(str(tmp_path), g, RUN)
    assert outcome.startswith("rejected: ") and reason in outcome, outcome
    assert all(torch.equal(a, b) for a, b in zip(weights(g).values(), fresh.values()))
    assert (g.rct.calls, g.fixes_used, g.cn) == (0, 0, (0.0, 0.0))


def test_a_save_into_a_directory_is_one_fault_then_saved_again(trained, tmp_path):
    os.mkdir(tmp_path / checkpoint.FILE)
    saver = checkpoint.Saver(str(tmp_path), RUN, 0.0)
    assert saver.due(1.0, trained) is None  # not due yet
    first = saver.due(2.0, trained)
    assert first.startswith("checkpoint save failed") and "is a directory" in first
    assert saver.due(4.0, trained) is None  # the same failure is said once
    os.rmdir(tmp_path / checkpoint.FILE)
    assert saver.due(6.0, trained) == "checkpoint saved again"
    assert checkpoint.restore(str(tmp_path), ground(), RUN) == "restored"
    assert not (tmp_path / (checkpoint.FILE + ".tmp")).exists()


def test_a_save_on_a_full_disk_is_a_fault_naming_it(trained, tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8k", "tmpfs", str(full)]).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    try:
        with open(full / "filler", "wb") as f:  # the disk is full when the save comes
            with pytest.raises(OSError):
                f.write(bytes(16 * 1024))
                f.flush()
        saver = checkpoint.Saver(str(full), RUN, -checkpoint.CHECKPOINT_S)
        problem = saver.due(0.0, trained)
        assert problem is not None and "disk full" in problem, problem
        assert os.listdir(full) == ["filler"]  # the partial file is gone
    finally:
        subprocess.run(["umount", str(full)], check=True)


@pytest.mark.wall
def test_on_the_mesh_a_nan_checkpoint_is_rejected_and_the_flight_goes_on(tmp_path):
    """Wall clock, RCT: once the ground's first checkpoint is on disk, its cn is made NaN (a valid torch file) and
    the ground is killed; the respawned one names the rejection, flies a new network, and the run completes."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "services.launch", "circle", "--clock", "wall", "--controller",
                             "rct", "--duration", "20", "--quiet", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ckpt = out / checkpoint.FILE
        deadline = time.monotonic() + 60
        while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        state = torch.load(ckpt, weights_only=True)
        torch.save({**state, "cn": (float("nan"), float("nan"))}, ckpt)
        ground_pid = next(p for p in processes_mentioning(str(out)) if _is(p, "services.ground"))
        os.kill(ground_pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["respawns"] == {"ground": 1}
    assert any(f["source"] == "ground" and "checkpoint rejected: cn = (nan, nan)" in f["what"] and
               "network new" in f["what"] for f in summary["faults"]), summary["faults"]
    assert all(summary["error_cm"][a]["max"] <= band for a, band in zip("xy", PD_BAND_CM))  # the failsafe's band

