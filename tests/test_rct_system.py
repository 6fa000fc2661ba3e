"""The paper's claims on the full nonlinear plant (in-process loop): RCT vs PD on the circle and the step."""
import numpy as np
import pytest

from services.inprocess import run
from services.options import build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time


def fly(scenario, controller, delay=0.0, **extra):
    return run(build({"scenario": scenario, "controller": controller, "link": {"delay": delay}, **extra}))


@pytest.fixture(scope="module")
def circle(reference):  # PD's and RCT's are also test_inprocess's and test_failsafe's
    return {name: reference({"scenario": "circle", "controller": c, "link": {"delay": d}}) for name, c, d in
            (("pd", "pd", 0.0), ("rct", "rct", 0.0), ("rct1", "rct", 1.0))}


def test_circle_without_delay_rct_cuts_the_error_to_a_third_and_to_the_papers_figures(circle):
    pd, rct = circle["pd"][0]["error_cm"], circle["rct"][0]["error_cm"]
    for axis in "xy":
        assert rct[axis]["max"] <= pd[axis]["max"] / 3
    assert rct["x"]["max"] <= 5.0
    assert rct["y"]["max"] <= 1.5


def test_circle_with_1s_delay_rct_still_beats_pd(circle):
    pd, rct1, rct = (circle[k][0]["error_cm"] for k in ("pd", "rct1", "rct"))
    for axis in "xy":
        assert rct1[axis]["max"] < pd[axis]["max"]
        assert rct1[axis]["rms"] < pd[axis]["rms"]
    assert rct1["x"]["max"] > rct["x"]["max"]  # and the delay costs something
    assert circle["rct1"][0]["delay_s"] == 1.0 and circle["rct1"][0]["controller"] == "rct"


def test_step_without_delay_settles_within_1cm_5s_after_the_ramp():
    summary, s = fly("step", "rct")
    after = s["t"] >= 20.0 + 5.0  # ramp ends at 20 s
    for axis in "xy":  # per axis, as the paper's error plots
        assert np.max(np.abs(s[f"{axis}_d"][after] - s[axis][after])) < 0.01


def test_training_signal_shrinks_and_compensation_is_applied(circle):
    summary, full = circle["rct"]  # its first 200 s are the 200 s run's, bit for bit (nothing reads the duration)
    s = {k: v[full["t"] < 200.0] for k, v in full.items()}
    path = build({"scenario": "circle"}).path
    vd = np.array([path.sample(t)[1][:2] for t in s["t"]])
    kp = 1.0  # onboard.kp; v = kp e + kd e_dot with kd = 1 (eq. 17)
    v = kp * np.column_stack([s["x_d"] - s["x"], s["y_d"] - s["y"]]) + (vd - np.column_stack([s["vx"], s["vy"]]))
    v = np.hypot(v[:, 0], v[:, 1])
    early, late = v[s["t"] < 20], v[s["t"] > 100]
    assert np.sqrt(np.mean(late**2)) < 0.6 * np.sqrt(np.mean(early**2))
    assert np.max(np.abs(s["cn_x"])) > 0.01  # the onboard really flies the compensated reference
    assert summary["rct"]["fixes_used"] > 3990 and not summary["rct"]["diverged"]  # 10 Hz for the 400 s


def test_same_seed_same_weights_and_trajectory():
    from services.compose import make_cores

    runs = []
    for _ in range(2):
        summary, s = fly("step", "rct", duration=20.0, seed=11)
        runs.append(s)
    assert all(np.array_equal(runs[0][k], runs[1][k]) for k in runs[0])
    opts = build({"scenario": "step", "controller": "rct", "seed": 11})
    w = [make_cores(opts)[2].rct.weights() for _ in range(2)]
    assert np.array_equal(w[0], w[1])
