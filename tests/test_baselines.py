"""The onboard baselines (docs/baselines.md): lqi's zero steady error, dob's estimate, the onboard mission path."""
import numpy as np
import pytest

import services
from services import parts
from services.launch import main as launch_main
from services.options import build

FORCE = (0.3, -0.2, 0.0)  # m/s^2, north and east


class Const:
    def __init__(self, config=None, ctx=None):
        pass

    def sample(self, t, state):
        return FORCE


def hover(onboard, seconds=40.0, **keywords):
    """The step path (1.5 m north in 15 s, then hover) under a constant force."""
    return services.simulate("step", disturbance=Const(), onboard_controller=onboard, duration=seconds, **keywords)


def error(flight, since, until=np.inf):
    a = flight.arrays
    span = (a["t"] >= since) & (a["t"] <= until)
    return np.hypot(a["x_d"] - a["x"], a["y_d"] - a["y"])[span]


def test_lqi_has_no_steady_error_under_a_constant_force_where_lqr_pd_has_an_offset():
    lqi = error(hover("lqi", 50.0), 45.0)
    assert lqi.max() < 1e-5 and lqi[-1] < lqi[0]  # m: under 0.01 mm 30 s after the step ends, and still falling
    assert error(hover("lqr-pd", 50.0), 45.0).min() > 0.1  # the paper's PD: a steady offset of over 10 cm


class Watch:
    """The dob part, its estimate recorded each tick."""

    def __init__(self, **table):
        self.inner = build({"scenario": "step", "onboard_controller": "dob", "dob": table}).make_part("onboard")
        self.dt = self.inner.dt
        self.estimates = []

    def command(self, s, ref):
        out = self.inner.command(s, ref)
        self.estimates.append(self.inner.estimate)
        return out


def test_dob_estimate_converges_to_a_constant_force_within_five_filter_times():
    watch = Watch(tau=1.0)
    flight = services.simulate("step", disturbance=Const(), onboard=watch, duration=20.0)
    est = np.array(watch.estimates)
    off = np.abs(est - np.array(FORCE[:2])).max(axis=1) / np.hypot(*FORCE[:2])  # heading stays 0: body = world
    assert off[: int(1.0 / 0.02)].min() > 0.3  # within one filter time it is still on its way
    assert off[int(5.0 / 0.02):].max() < 0.05  # from 5 tau = 5 s on, within 5 % of the force, for good
    # Cancelled: 3 mm is left (lqr-pd: 14 cm), the nominal model's error in the moment rows at the new attitude.
    assert error(flight, 18.0).max() < 5e-3


def test_the_onboard_mission_path_does_not_see_the_links_delay():
    def step(**keywords):
        return services.fly("step", onboard_controller="lqi", no_disturbance=True, duration=20.0, **keywords)

    late = step(delay=1.0, set={"onboard.path": "mission"})
    assert all(np.array_equal(late.arrays[k], step(set={"onboard.path": "mission"}).arrays[k])
               for k in ("x", "y", "lat", "lon"))  # with the pd ground there is nothing else on the link
    linked = step(delay=1.0)
    # The link's path is 1 s late, 10 cm behind at 0.1 m/s; on board only the start of the ramp costs 3 cm.
    assert error(linked, 0.0).max() > 0.08 and error(late, 0.0).max() < 0.04


class Nudge:
    def __init__(self, config, ctx):
        pass

    def step(self, now, fix):
        return (0.02, -0.01), (0.0, 0.0)


def test_in_mission_mode_the_grounds_compensation_is_added_to_the_onboard_path(monkeypatch):
    monkeypatch.setitem(parts.REGISTRY["compensator"], "nudge", None)
    parts.register("compensator", "nudge", Nudge)
    for onboard in ("lqi", "dob"):
        flight = hover(onboard, 30.0, controller="nudge", delay=0.5, set={"onboard.path": "mission"})
        a = flight.arrays
        assert a["cn_x"][-1] == 0.02 and a["cn_y"][-1] == -0.01
        assert abs(a["x"][-1] - (1.5 + 0.02)) < 1e-3 and abs(a["y"][-1] + 0.01) < 1e-3, onboard


@pytest.mark.parametrize("args, needle", [
    (["--set", "onboard_controller='lqr'"], "onboard_controller: unknown 'lqr'"),
    (["--set", "onboard_controller='lqi'", "--set", "lqi.q_int=-0.1"], "lqi: q_int must be a non-negative"),
    (["--set", "onboard_controller='lqi'", "--set", "lqi.q_pos=-1"], "lqi: q_pos must be a non-negative"),
    (["--set", "onboard_controller='dob'", "--set", "dob.tau=-1"], "dob: tau must be a positive"),
    (["--set", "onboard.path='sky'"], "onboard: controller option path must be"),
    (["--set", "dob.tau=2"], "dob.tau: set, but onboard_controller = 'lqr-pd'"),
])
def test_a_bad_baseline_option_fails_at_start_naming_it(args, needle, capsys):
    assert launch_main(["circle", "--in-process", "--duration", "1", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
