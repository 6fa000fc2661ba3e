"""The delay-aware RCT (issue 10): step and circle over a delayed link, long and lossy links, the clocks, the
delay estimator, options. In-process runs (the mesh equals them: tests/test_mesh.py)."""
import numpy as np
import pytest

from services import graph
from services.inprocess import Observer, run
from services.options import OptionError, build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

LOSSY_3S = {"delay": 3.0, "jitter": 0.3, "loss": 10.0}
CLOCKS = {"clock_offset": 0.5, "clock_drift_ppm": 100.0}


def fly(scenario, controller, link, **extra):
    return run(build({"scenario": scenario, "controller": controller, "link": link, **extra}))


def per_axis_max_cm(series, t_from=0.0):
    m = series["t"] >= t_from
    return {a: 100 * float(np.max(np.abs(series[f"{a}_d"][m] - series[a][m]))) for a in "xy"}


@pytest.fixture(scope="module")
def circle_1s():
    return fly("circle", "rct-da", {"delay": 1.0})


def test_step_at_1s_each_way_settles_after_the_ramp():
    _, s = fly("step", "rct-da", {"delay": 1.0})
    assert per_axis_max_cm(s)["x"] <= 6.0
    late = per_axis_max_cm(s, 25.0)  # ramp end + 5 s
    assert late["x"] <= 1.5 and late["y"] <= 1.5


def test_circle_at_1s_each_way(circle_1s):
    summary, s = circle_1s
    e = summary["error_cm"]
    assert e["x"]["max"] <= 2.5 and e["y"]["max"] <= 1.2
    assert summary["controller"] == "rct-da" and not summary["rct"]["diverged"]
    assert np.max(np.abs(s["cn_x"])) > 0.05  # the compensation is really flown


def test_the_vibration_keeps_its_skill(circle_1s):
    skill = circle_1s[0]["rct"]
    assert min(skill["skill"]) >= 0.95 and min(skill["skill_min"]) >= 0.8, skill  # flown nearly whole


def test_a_force_with_no_skill_at_the_horizon_is_not_flown():
    """A random force of 0.5 s correlation time, 2 s each way (horizon about 4.3 s): no prediction has skill there.
    Flown whole, rct-da's prediction adds its error to the force's (several times PD's); scaled by g, rct-da is
    about PD."""
    tree = {"scenario": "circle", "duration": 60.0, "link": {"delay": 2.0},
            "disturbance": {"amp_x": 0.0, "amp_y": 0.0, "noise_std": 0.3, "noise_tau": 0.5, "ramp_s": 5.0}}
    pd = run(build(tree))[0]["error_cm"]
    summary = run(build({**tree, "controller": "rct-da"}))[0]
    whole = run(build({**tree, "controller": "rct-da", "rct_da": {"skill_scale": False}}))[0]["error_cm"]
    assert max(summary["rct"]["skill"]) < 0.3, summary["rct"]
    e = summary["error_cm"]
    for axis in "xy":
        assert e[axis]["rms"] <= 1.3 * pd[axis]["rms"] and e[axis]["max"] <= 2.5 * pd[axis]["max"], (axis, e, pd)
        assert whole[axis]["rms"] > 2 * pd[axis]["rms"], (axis, whole, pd)  # the force is not predictable


def test_circle_3s_jitter_loss_cuts_pd_to_a_third_per_axis():
    pd = fly("circle", "pd", LOSSY_3S)[0]["error_cm"]
    da = fly("circle", "rct-da", LOSSY_3S)[0]["error_cm"]
    for axis in "xy":
        assert da[axis]["max"] <= pd[axis]["max"] / 3, (axis, da[axis]["max"], pd[axis]["max"])


def test_gps_noise_and_latency_at_1s_cut_pd_to_a_third_on_the_circle():
    sensors = {"gps_std": 0.02, "gps_latency": 0.1}
    pd = fly("circle", "pd", {"delay": 1.0}, sensors=sensors)[0]["error_cm"]
    da = fly("circle", "rct-da", {"delay": 1.0}, sensors=sensors)[0]["error_cm"]
    for axis in "xy":
        assert da[axis]["max"] <= pd[axis]["max"] / 3, (axis, da[axis]["max"], pd[axis]["max"])


class EstimateAndFixErrors(Observer):
    """Per tick, the onboard's estimate against the true pose (read once the onboard's step has put its command);
    per fresh fix (age = the latency), the fix against the true pose at the time it measured."""

    def start(self, nodes):
        self.onboard = nodes["onboard"].core
        self.poses, self.est_err, self.gps_err = {}, [], []

    def on(self, suffix, msg, t_ns):
        if suffix == graph.POSE:
            self.poses[msg.stamp_ns] = msg
        elif suffix == graph.CMD:
            pose, s = self.poses[msg.stamp_ns], self.onboard.sensing.estimator.x
            self.est_err.append(np.hypot(s[0][0] - pose.x, s[1][0] - pose.y))
        elif suffix == graph.GPS_SENT and msg.age_ns == 100_000_000:
            true = self.poses[msg.stamp_ns - msg.age_ns]
            self.gps_err.append(np.hypot(msg.x - true.x, msg.y - true.y))


def test_onboard_estimate_beats_the_raw_gps():
    opts = build({"scenario": "circle", "duration": 30.0,
                  "sensors": {"gps_std": 0.02, "gps_latency": 0.1, "gps_dropout": 10.0, "att_std": 0.002,
                              "rate_std": 0.01}})
    errors = EstimateAndFixErrors()
    run(opts, errors)
    assert errors.onboard.sensing.sensors.dropouts > 0 and len(errors.est_err) == 1500
    rms = lambda a: float(np.sqrt(np.mean(np.square(a[len(a) // 5:]))))  # noqa: E731
    assert rms(errors.est_err) < 0.5 * rms(errors.gps_err), (rms(errors.est_err), rms(errors.gps_err))


def test_circle_5s_each_way_never_worse_than_pd():
    pd = fly("circle", "pd", {"delay": 5.0})[0]["error_cm"]
    summary, _ = fly("circle", "rct-da", {"delay": 5.0})
    for axis in "xy":
        assert summary["error_cm"][axis]["max"] < pd[axis]["max"]
        assert summary["error_cm"][axis]["rms"] < pd[axis]["rms"]


def test_clock_offset_and_drift_change_the_result_by_at_most_10_percent(circle_1s):
    base = circle_1s[0]["error_cm"]
    skewed = fly("circle", "rct-da", {"delay": 1.0, **CLOCKS})[0]["error_cm"]
    for axis in "xy":
        assert abs(skewed[axis]["max"] - base[axis]["max"]) <= 0.1 * base[axis]["max"]


def test_delay_estimator_converges_in_20s_with_skewed_clocks():
    link = {"delay": 1.0, "jitter": 0.05, "distribution": "normal", **CLOCKS}
    est = fly("circle", "rct-da", link, duration=20.0)[0]["delay_estimate"]
    assert abs(est["up_delay_s"] - 1.0) <= 0.01 and abs(est["down_delay_s"] - 1.0) <= 0.01
    assert abs(est["offset_s"] - 0.5) <= 0.01
    assert 0.0 < est["offset_std_s"] < 0.05  # and it says how sure it is
    assert 0.03 < est["up_jitter_s"] < 0.07


def test_clock_offset_leaves_pd_and_rct_unchanged():
    for controller in ("pd", "rct"):
        a = fly("step", controller, {"delay": 0.5}, duration=30.0)[1]
        b = fly("step", controller, {"delay": 0.5, **CLOCKS}, duration=30.0)[1]
        assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["y"], b["y"])


def test_bad_rct_da_option_names_the_field():
    with pytest.raises(OptionError, match="rct_da: .*lr"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"lr": 5.0}})
    with pytest.raises(OptionError, match="rct_da: skill_tau must be > 0"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"skill_tau": 0.0}})
    with pytest.raises(OptionError, match="rct_da: skill_start must be <= 1"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"skill_start": 1.5}})
    with pytest.raises(OptionError, match="rct_da: unknown key"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"bogus": 1}})
    with pytest.raises(OptionError, match=r"rct_da.lr: set, but controller = 'pd' does not use \[rct_da\]"):
        build({"scenario": "step", "rct_da": {"lr": 0.01}})  # it would be ignored
    with pytest.raises(OptionError, match="sensors: .*gps_dropout"):
        build({"scenario": "step", "sensors": {"gps_dropout": 120.0}})
    with pytest.raises(OptionError, match="clock_drift_ppm"):
        build({"scenario": "step", "link": {"clock_drift_ppm": 5000.0}})


def test_clock_model_round_trips_every_stamp():
    from services.link.clock_model import ClockModel

    ticks = np.arange(0, 36_000 * 10**9, 20_000_000 * 397, dtype=np.int64)
    odd = np.arange(0, 36_000 * 10**9, 7_919_000_003, dtype=np.int64)
    for ppm in (100.0, -100.0, 999.0, -999.0):
        c = ClockModel(-0.5, ppm)
        assert all(c.true_ns(c.ground_ns(int(t))) == t for t in ticks)
        assert all(abs(c.true_ns(c.ground_ns(int(t))) - t) <= 1 for t in odd)
    c = ClockModel(-0.5, 100.0)
    assert c.ground_ns(10**12) == 10**12 + 10**8 - 5 * 10**8  # 1000 s: +100 ms drift, -0.5 s offset


def test_delay_estimator_splits_an_asymmetric_link_as_ntp_does():
    """0.5 s up and 1.0 s down: one-way delays are not observable, the filter reports 0.75 s each way and puts
    the half-difference into the offset, as NTP's symmetric assumption must."""
    est = fly("circle", "rct-da", {"delay": 1.0, "up": {"delay": 0.5}}, duration=20.0)[0]["delay_estimate"]
    assert abs(est["up_delay_s"] - 0.75) < 0.01 and abs(est["down_delay_s"] - 0.75) < 0.01
    assert abs(est["offset_s"] + 0.25) < 0.01
    common = fly("circle", "rct-da", {"delay": 1.0, "up": {"delay": 0.5}}, duration=20.0,
                 rct_da={"common_clock": True})[0]["delay_estimate"]
    assert abs(common["up_delay_s"] - 0.5) < 0.01 and abs(common["down_delay_s"] - 1.0) < 0.01


def test_an_outage_of_the_down_link_is_flown_through_on_the_preview():
    """The preview carries the flight through a gap for as long as the onboard trusts it: with the link timeout
    raised past the outage, an 8 s outage costs almost nothing. By default the failsafe takes over 0.5 s after
    the preview runs out (PD on the mission, C_N faded), which keeps the flight in the PD band."""
    link = {"delay": 1.0, "down": {"outages": [[100.0, 108.0]]}}
    summary = fly("circle", "rct-da", link, onboard={"link_timeout": 10.0})[0]
    e = summary["error_cm"]
    assert e["x"]["max"] <= 2.5 and e["y"]["max"] <= 2.5  # measured 1.40 / 1.16 (rct: 3.2 / 19.3)
    assert summary["faults"] == []
    summary, series = fly("circle", "rct-da", link)
    assert [f["what"].split(" ")[0] for f in summary["faults"]] == ["silent", "back", "compensation"]
    assert 100.4 <= summary["faults"][0]["t"] <= 101.0  # the preview runs out with the outage, then the timeout
    e = summary["error_cm"]
    assert e["x"]["max"] <= 20.0 and e["y"]["max"] <= 15.0  # the PD band
    assert max(per_axis_max_cm(series, 140.0).values()) <= 2.5  # back on the compensated flight


def test_report_plots_the_delay_estimate(tmp_path):
    from services.analysis.__main__ import report
    from services.analysis.synth import record_run

    path = str(tmp_path / "run.mcap")
    record_run(build({"scenario": "circle", "controller": "rct-da", "duration": 15.0,
                      "link": {"delay": 0.5, **CLOCKS}}), path)
    m = report(path, str(tmp_path / "out"))
    assert any(f.endswith("delay_estimate.png") for f in m["figures"])
    assert (tmp_path / "out" / "delay_estimate.png").stat().st_size > 10_000
