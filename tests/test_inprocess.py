import json
import subprocess
import sys

import numpy as np
import pytest

from services.inprocess import run
from services.launch import main as launch_main
from services.options import OptionError, build


def fly(**tree):
    return run(build(tree))


@pytest.fixture(scope="module")
def circle_pd(reference):  # also test_rct_system's
    return reference({"scenario": "circle", "controller": "pd"})


@pytest.fixture(scope="module")
def step_pd():
    return fly(scenario="step", controller="pd")


def test_pd_step_without_disturbance_settles_within_2cm():
    summary, s = fly(scenario="step", disturbance={"enabled": False})
    after = s["t"] > 60.0  # ramp ends at 20 s
    assert np.all(np.abs(s["x"][after] - 1.5) < 0.02)
    assert np.all(np.abs(s["y"]) < 0.02)


def test_pd_step_with_disturbance_oscillates_as_in_fig_8(step_pd):
    _, s = step_pd
    after = s["t"] > 25.0
    err = s["x_d"][after] - s["x"][after]
    assert np.max(np.abs(err)) > 0.05  # does not settle
    assert np.any(err > 0.02) and np.any(err < -0.02)  # swings to both sides of the target


def test_pd_circle_errors_lie_in_the_papers_band(circle_pd):
    summary, _ = circle_pd
    e = summary["error_cm"]
    assert 10.0 <= e["x"]["max"] <= 20.0
    assert 5.0 <= e["y"]["max"] <= 15.0


def test_commands_never_exceed_saturation(circle_pd, step_pd):
    for _, s in (circle_pd, step_pd):
        assert np.max(np.abs(s["lat"])) <= 0.096 and np.max(np.abs(s["lon"])) <= 0.096
        assert np.max(np.abs(s["col"])) <= 0.183 and np.max(np.abs(s["ped"])) <= 0.38


def test_same_seed_same_run_other_seed_other_run():
    a = fly(scenario="step", seed=3, duration=30.0)[1]
    b = fly(scenario="step", seed=3, duration=30.0)[1]
    c = fly(scenario="step", seed=4, duration=30.0)[1]
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["x"], c["x"])


def test_summary_and_time_series_files(tmp_path):
    out = tmp_path / "run"
    assert launch_main(["step", "--in-process", "--duration", "4", "--out", str(out), "--seed", "5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "controller", "delay_s", "seed", "mode", "clock", "sim_s", "wall_s"):
        assert key in summary
    assert summary["mode"] == "in-process" and summary["seed"] == 5 and summary["sim_s"] == pytest.approx(4.0)
    assert set(summary["error_cm"]["x"]) == {"rms", "max"}
    series = np.load(out / "timeseries.npz")
    assert len(series["t"]) == 200 and {"x_d", "x", "lat", "cn_x"} <= set(series.files)


@pytest.mark.parametrize("tree, field", [
    ({"scenario": "spiral"}, "scenario"),
    ({"scenario": "step", "controller": "mpc"}, "controller"),
    ({"scenario": "step", "duration": -1.0}, "duration"),
    ({"scenario": "step", "duration": 0.01}, "duration"),
    ({"scenario": "step", "duration": 1e9}, "duration"),
    ({"scenario": "step", "seed": -2}, "seed"),
    ({"scenario": "step", "plant": {"m": 0.0}}, "plant"),
    ({"scenario": "step", "plant": {"mass": 1.0}}, "mass"),
    ({"scenario": "step", "disturbance": {"freq": float("nan")}}, "freq"),
    ({"scenario": "step", "link": {"delay": -1.0}}, "delay"),
    ({"scenario": "step", "plant_dt": 0.03}, "plant_dt"),
    ({"scenario": "step", "bogus": 1}, "bogus"),
    ({"scenario": "step", "clock": "wall"}, "clock"),
    ({"scenario": "step", "logger": False}, "logger"),  # the in-process loop would ignore it
])
def test_bad_options_name_the_field(tree, field):
    with pytest.raises(OptionError, match=field):
        build(tree)


def test_cli_reports_bad_input_without_a_traceback():
    proc = subprocess.run([sys.executable, "-m", "services.launch", "circle", "--in-process", "--duration", "-5"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "duration" in proc.stderr and "Traceback" not in proc.stderr
