"""The ground baselines pi and pi-smith (services/ground/pi.py, pi_smith.py) and the ground's precise track
(`sensors.ground_track`, services/onboard/sensors.py): their defining behaviour, in process; the mesh equals it."""
import numpy as np
import pytest

from services import graph
from services.inprocess import Observer
from services.inprocess import run as run_inprocess
from services.launch import main as launch_main
from services.mesh_run import run_mesh
from services.options import OptionError, build

AT_3S = {"scenario": "circle", "duration": 100.0, "link": {"delay": 3.0}}
NOISY = {"gps_std": 0.05, "gps_vel_std": 0.02}


def _max_cm(series, part=slice(None)):
    """Max |error| per axis (cm) over the ticks `part`."""
    return [float(np.max(np.abs(series[f"{a}_d"][part] - series[a][part]))) * 100 for a in ("x", "y")]


@pytest.fixture(scope="module")
def at_3s():
    """The circle at 3 s each way, 100 s: PD, pi and pi-smith with the same ki (0.5 /s, the default)."""
    return {c: run_inprocess(build({**AT_3S, "controller": c}))[1] for c in ("pd", "pi", "pi-smith")}


def test_pi_smith_is_stable_at_3_s_each_way_and_better_than_pd_where_pi_diverges(at_3s):
    n = len(at_3s["pd"]["t"])
    first, last = slice(0, n // 2), slice(n // 2, n)
    pd, pi, smith = _max_cm(at_3s["pd"]), _max_cm(at_3s["pi"]), _max_cm(at_3s["pi-smith"])
    # PD about 15 / 13.5 cm; pi-smith about 5.8 / 2.3 cm, settled below 2 cm in the second half.
    assert all(s < p / 2 for s, p in zip(smith, pd)), (smith, pd)
    assert max(_max_cm(at_3s["pi-smith"], last)) < 2.5
    # pi, the same integrator without the predictor, diverges: an oscillation that grows until C_N rides its
    # clamp (1 m), about 130 cm of error, far worse than PD.
    assert all(q > 3 * p for q, p in zip(pi, pd)), (pi, pd)
    assert max(_max_cm(at_3s["pi"], first)) < max(_max_cm(at_3s["pi"], last))
    assert np.max(np.abs(at_3s["pi"]["cn_x"][last])) > 0.99


def test_with_zero_gain_pi_flies_pd_exactly_and_pi_smith_sends_no_compensation():
    tree = {"scenario": "step", "duration": 8.0, "link": {"delay": 0.5}}
    pd = run_inprocess(build(tree))[1]
    zero = run_inprocess(build({**tree, "controller": "pi", "pi": {"ki": 0.0}}))[1]
    assert np.array_equal(zero["x"], pd["x"]) and np.array_equal(zero["y"], pd["y"])
    # pi-smith's path comes through rct-da's preview (on time), so only its compensation is PD's: none.
    zero = run_inprocess(build({**tree, "controller": "pi-smith", "pi_smith": {"ki": 0.0}}))[1]
    assert not np.any(zero["cn_x"]) and not np.any(zero["cn_y"])


@pytest.mark.parametrize("controller,table", [("pi", "pi"), ("pi-smith", "pi_smith")])
def test_a_negative_gain_fails_at_start_naming_the_field(controller, table):
    with pytest.raises(OptionError, match=rf"^{table}: ki must be a finite number >= 0, got -0.5"):
        build({"scenario": "circle", "controller": controller, table: {"ki": -0.5}})


def test_a_bad_ground_track_fails_at_start_in_one_line(capsys):
    assert launch_main(["circle", "--in-process", "--set", 'sensors.ground_track="radar"']) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sensors: ground_track: unknown 'radar'" in err, err
    with pytest.raises(OptionError, match="sensors: ground_track: 'rtk' .* the sensors are ideal"):
        build({"scenario": "circle", "sensors": {"ground_track": "rtk"}})


class Fixes(Observer):
    """Each GPS fix sent up the link, against the true pose of its tick: (fix - truth) in x, y (m)."""

    def __init__(self):
        self.poses, self.errors = {}, []

    def on(self, suffix, msg, t_ns):
        if suffix == graph.POSE:
            self.poses[msg.stamp_ns] = msg
        elif suffix == graph.GPS_SENT:
            true = self.poses[msg.stamp_ns - msg.age_ns]
            self.errors.append((msg.x - true.x, msg.y - true.y))


@pytest.fixture(scope="module")
def tracked():
    """20 s of the circle with 5 cm GPS noise: the ground's fixes from the GPS, then from the precise track."""
    tree = {"scenario": "circle", "duration": 20.0, "controller": "pd", "link": {"delay": 0.5}}
    out = {}
    for track in ("gps", "rtk"):
        fixes = Fixes()
        series = run_inprocess(build({**tree, "sensors": {**NOISY, "ground_track": track}}), fixes)[1]
        out[track] = (np.array(fixes.errors), series)
    return out


def test_with_the_ground_track_the_fixes_carry_the_tracks_noise_not_the_gps(tracked):
    gps, rtk = (float(np.std(tracked[t][0])) for t in ("gps", "rtk"))
    assert 0.04 < gps < 0.06  # the receiver's 5 cm
    assert 0.004 < rtk < 0.006  # the track's 5 mm (sensors.track_std)


def test_the_ground_track_leaves_the_onboards_own_flight_as_it_was(tracked):
    # With pd the ground adds nothing: the aircraft flies on its own noisy GPS estimate either way, bit for bit.
    for name in ("x", "y", "lat", "lon"):
        assert np.array_equal(tracked["gps"][1][name], tracked["rtk"][1][name]), name


@pytest.mark.parametrize("controller", ["pi", "pi-smith"])
def test_mesh_equals_in_process_to_1e_9(tmp_path, controller):
    tree = {"scenario": "circle", "controller": controller, "duration": 6.0, "seed": 3,
            "link": {"delay": 0.3, "jitter": 0.1, "loss": 10.0}, "sensors": {**NOISY, "ground_track": "rtk"}}
    out = str(tmp_path)
    summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    _, ref = run_inprocess(build(tree))
    for name in ("x", "y", "z", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
    assert np.max(np.abs(ref["cn_x"])) > 0


def test_the_integral_stops_at_its_clamp_and_comes_off_it_at_once():
    """Anti-windup: 100 s of a 10 m error leaves C_N at max_output (1 m), not 500 m, so a reversed error moves
    it back at once: 1 s of -0.1 m at ki 0.5 takes 5 cm off."""
    from services.ground.core import Fix, PathPoint
    from services.ground.pi import PI, PIConfig
    from services.options import build as build_opts
    from services.parts import context_of

    pi = PI(PIConfig(), context_of(build_opts({"scenario": "circle", "controller": "pi"})))
    here = PathPoint(0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    for k in range(1, 1011):
        t, e = k * 0.1, (10.0 if k <= 1000 else -0.1)
        cn, _ = pi.step(here, Fix(t, (-e, 0.0), (0.0, 0.0), here, (0.0, 0.0), 1.0, None))
        if k == 1000:
            assert cn[0] == 1.0
    assert cn[0] == pytest.approx(0.95)


@pytest.mark.parametrize("controller", ["pi", "pi-smith"])
def test_while_the_up_link_is_out_the_compensation_fades(controller):
    """Blind for 10 s (the up link out from 40 s): C_N decays with forget_tau (20 s) instead of being held."""
    tree = {"scenario": "circle", "controller": controller, "duration": 50.0,
            "link": {"delay": 0.5, "up": {"outages": [[40.0, 60.0]]}}}
    cn = np.abs(run_inprocess(build(tree))[1]["cn_x"])
    at = {t: cn[int(t / 0.02)] for t in (41.5, 49.5)}  # blind from about 40.5 + link_timeout on
    assert at[41.5] > 0.02
    assert at[49.5] == pytest.approx(at[41.5] * np.exp(-8.0 / 20.0), rel=0.02)
