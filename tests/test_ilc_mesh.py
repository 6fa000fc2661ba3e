"""ILC on the mesh of real processes: it equals the in-process loop to 1e-9 m with its maps learnt and flown; at
1x, a ground killed once its map is learnt resumes from its checkpoint, so that the lap after the respawn is
within 10 % of the lap before, where a ground respawned without the checkpoint is clearly worse (issue 20)."""
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from services.ground import checkpoint
from services.mesh_run import run_mesh
from services.options import build

from test_ilc import PERIOD, TREE
from tests.helpers.launch import ROOT
from test_mesh import processes_mentioning
from test_wall import _is

def test_ilc_mesh_equals_in_process_to_1e_9(tmp_path, reference):
    """Three laps over a lossy link: the map is flown from the second, the correction K is learnt from the second's
    second half and flown in the third (kernels: the mesh's code in process too)."""
    tree = {**TREE, "duration": 3 * PERIOD, "seed": 3, "kernels": "python",
            "link": {"delay": 0.3, "jitter": 0.1, "loss": 10.0}, "ilc": {**TREE["ilc"], "k_after": 0.5}}
    out = str(tmp_path)
    summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    ref_summary, ref = reference(tree)
    for name in ("x", "y", "z", "vx", "vy", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
    assert summary["link"] == ref_summary["link"] and ref_summary["link"]["up"]["dropped"] > 0
    learnt = ref_summary["rct"]["ilc"]["map"]
    assert np.max(np.abs(learnt["m"])) > 0.01 and np.max(np.abs(learnt["k"])) > 0.001


# 15 s laps: with 10 s laps rct-da's network alone (which a fresh ground has) flies as well as the learnt map.
LAP = 15.0
# s of the run, in the fifth lap: the map is flown from about 17 s and has learnt from three passes by then, where
# it is worth twice the previewed path flown without it (a kill in the third lap, at 32 s: 1.26 x in a loaded run).
KILL_AT = 62.0
DURATION = 6 * LAP  # the respawn and the compensation back in the fifth lap (7 s in practice), the sixth whole
# q_sigma 0.4 s: on these laps the learnt map then halves the rms error of the previewed path flown without it
# (3.3 against 7.3 cm in lap 4, in process), where with 0.2 s it took off 15 % in four laps.
RESPAWN = {**TREE, "circle": {"period": LAP}, "plugin": {"disturbance": {"period": LAP}}, "link": {"delay": 1.0},
           "ilc": {**TREE["ilc"], "q_sigma": 0.4},
           "watchdog": {"misses_per_1000": 50.0}}  # two flights side by side: judged on the resume, not deadlines


def _sets(tree: dict, prefix: str = "") -> list[str]:
    """The tree as the launcher's --set KEY=VALUE arguments (TOML values)."""
    out = []
    for k, v in tree.items():
        if isinstance(v, dict):
            out += _sets(v, f"{prefix}{k}.")
        else:
            out += ["--set", f"{prefix}{k}={json.dumps(v)}"]
    return out


def _fly_and_kill(out, fresh: bool):
    """A 1x run of RESPAWN whose ground is SIGKILLed right after its checkpoint of KILL_AT s is written (saves come
    every CHECKPOINT_S of run time); `fresh`: the checkpoint is then deleted, so the respawn starts new.
    Returns (exit code, stderr, summary, series)."""
    tree = {k: v for k, v in RESPAWN.items() if k not in ("scenario", "controller")}
    cmd = [sys.executable, "-m", "services.launch", "circle", "--clock", "wall", "--controller", "ilc",
           "--duration", str(DURATION), "--no-logger", "--quiet", "--out", str(out), *_sets(tree)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    reader.start()
    ckpt, seen, writes = os.path.join(out, checkpoint.FILE), None, 0
    try:
        deadline = time.monotonic() + DURATION + 60
        while writes < round(KILL_AT / checkpoint.CHECKPOINT_S) and proc.poll() is None \
                and time.monotonic() < deadline:
            try:
                stamp = os.stat(ckpt).st_mtime_ns
            except FileNotFoundError:
                stamp = None
            if stamp is not None and stamp != seen:
                seen, writes = stamp, writes + 1
            time.sleep(0.01)
        ground = [p for p in processes_mentioning(str(out)) if _is(p, "services.ground")]
        os.kill(ground[0], signal.SIGKILL)
        if fresh:
            os.unlink(ckpt)
        proc.wait(timeout=DURATION + 120)
    finally:
        proc.kill()
    reader.join(5)
    summary = json.load(open(os.path.join(out, "summary.json")))
    return proc.returncode, "".join(err), summary, dict(np.load(os.path.join(out, "timeseries.npz")))


# The 1x respawn pair killed at 32 s and compared the max error until this round: its counterfactual was not sharp
# (a fresh ground 12.65 -> 12.80 cm once in a whole suite). Killed at 62 s and compared in rms, with a busy second
# core, five runs: resumed 0.91-0.94 x the lap before, fresh 1.66-1.93 x (docs/ilc.md, "Respawn"). It takes about
# 105 s of wall, so make test leaves it out; ROTORLINK_MANUAL=1 runs it.
manual = pytest.mark.skipif(not os.environ.get("ROTORLINK_MANUAL"), reason="1x respawn pair: ROTORLINK_MANUAL=1")


@pytest.fixture(scope="module")
def respawns(tmp_path_factory):
    """The same 1x flight twice, side by side: the ground killed and respawned from its checkpoint, and without."""
    with ThreadPoolExecutor(2) as pool:
        runs = {kind: pool.submit(_fly_and_kill, tmp_path_factory.mktemp(kind), kind == "fresh")
                for kind in ("resumed", "fresh")}
        return {kind: run.result() for kind, run in runs.items()}


def _laps(summary: dict, series: dict) -> tuple[float, float]:
    """The rms error (m, horizontal) of the lap before the kill, and of the next whole lap of the path once the
    down link has the compensation back in full. The rms, not the max: a ground without its map flies the
    previewed path with no compensation, whose max on these laps is within a few % of the map's (12.8 against
    12.4 cm), its rms twice it (docs/ilc.md, "Respawn")."""
    faults = summary["faults"]
    t_kill = next(f["t"] for f in faults if f["source"] == "ground" and "SIGKILL" in f["what"])
    t_back = next(f["t"] for f in faults if f["t"] > t_kill and f["what"] == "compensation restored")
    lap = math.ceil(t_back / LAP) * LAP
    t, error = series["t"], np.hypot(series["x_d"] - series["x"], series["y_d"] - series["y"])
    assert lap + LAP <= t[-1] + 0.05, f"the compensation came back at {t_back} s: no whole lap after it"

    def rms(a: float, b: float) -> float:
        return float(np.sqrt(np.mean(error[(t >= a) & (t < b)] ** 2)))

    return rms(t_kill - LAP, t_kill), rms(lap, lap + LAP)


@manual
@pytest.mark.wall
def test_a_respawned_ground_resumes_with_its_learnt_map(respawns):
    code, err, summary, series = respawns["resumed"]
    assert code == 0 and summary["status"] == "completed", (summary["status"], summary["faults"], err[-3000:])
    assert summary["respawns"] == {"ground": 1}
    assert any(f["source"] == "ground" and "restored from its checkpoint" in f["what"] for f in summary["faults"])
    before, after = _laps(summary, series)
    print(f"resumed: rms error the lap before {before * 100:.2f} cm, the lap after {after * 100:.2f} cm")
    assert after <= 1.1 * before, (before, after)


@manual
@pytest.mark.wall
def test_a_ground_respawned_without_its_checkpoint_is_clearly_worse(respawns):
    """The counterfactual: the same kill with the checkpoint deleted, so the test above can fail."""
    code, err, summary, series = respawns["fresh"]
    assert code == 0 and summary["status"] == "completed", (summary["status"], summary["faults"], err[-3000:])
    assert any(f["source"] == "ground" and "no checkpoint, network new" in f["what"] for f in summary["faults"])
    before, after = _laps(summary, series)
    resumed = _laps(*respawns["resumed"][2:])[1]
    print(f"fresh: rms error the lap before {before * 100:.2f} cm, the lap after {after * 100:.2f} cm, resumed "
          f"{resumed * 100:.2f}")
    assert after >= 1.2 * before and after >= 1.2 * resumed, (before, after, resumed)
