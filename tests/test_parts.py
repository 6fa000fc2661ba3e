"""The plug-in seam (services/parts.py): parts by name or module:Class, their option tables, ignored options."""
import math

import numpy as np
import pytest

from services import parts
from services.ground.core import make_ground
from services.ground.trajectory import FigureEight, Waypoints
from services.inprocess import run
from services.launch import main as launch_main
from services.options import OptionError, build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

PLUGINS = '''
from dataclasses import dataclass

from services.ground.trajectory import Circle
from services.onboard.controller import ControllerConfig, lqr_pd


class NoForce:
    def __init__(self, config, ctx):
        pass

    def sample(self, t):
        return (0.0, 0.0, 0.0)


class MyPD:
    """The built-in LQR-PD, wrapped: a plug-in onboard controller."""

    def __init__(self, config, ctx):
        self.inner = lqr_pd(ControllerConfig(), ctx)
        self.dt = ctx.dt

    def command(self, s, ref):
        return self.inner.command(s, ref)


class Ring:
    @dataclass(frozen=True)
    class Config:
        diameter: float = 1.5  # m
        period: float = 400.0  # s

    def __init__(self, config, ctx):
        self.circle = Circle(config.diameter, config.period)
        self.duration = 400.0

    def sample(self, t):
        return self.circle.sample(t)
'''


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    (tmp_path / "myparts.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "myparts"


def fly(**tree):
    return run(build({"duration": 6.0, **tree}))[1]


def same(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_plug_in_disturbance_onboard_controller_and_path_reproduce_the_built_ins(plugins):
    assert same(fly(scenario="circle", disturbance_model="myparts:NoForce"),
                fly(scenario="circle", disturbance={"enabled": False}))
    assert same(fly(scenario="circle", controller="rct", onboard_controller="myparts:MyPD"),
                fly(scenario="circle", controller="rct"))
    assert same(fly(scenario="myparts:Ring", plugin={"path": {"diameter": 3.0}}),
                fly(scenario="circle", circle={"diameter": 3.0}))


def test_a_built_in_is_registered_in_one_line(monkeypatch):
    class Half:
        def __init__(self, config, ctx):
            pass

        def step(self, now, fix):
            return (0.01, 0.0), (0.0, 0.0)

    monkeypatch.setitem(parts.REGISTRY["compensator"], "half", None)
    parts.register("compensator", "half", Half)
    s = fly(scenario="step", controller="half")
    assert s["cn_x"][-1] == 0.01 and not same(s, fly(scenario="step"))


def test_the_built_in_rct_meets_the_protocol():
    opts = build({"scenario": "circle", "controller": "rct"})
    assert isinstance(opts.make_part("compensator"), parts.Compensator)
    assert isinstance(opts.path, parts.Path)
    assert isinstance(opts.make_part("onboard"), parts.OnboardController)
    assert isinstance(opts.make_part("disturbance"), parts.Disturbance)
    assert isinstance(make_ground(opts), parts.Ground)
    da = build({"scenario": "circle", "controller": "rct-da"})
    assert da.part("compensator").ground and isinstance(make_ground(da), parts.Ground)


@pytest.mark.parametrize("args, needle", [
    (["--set", "rct.kp=2"], "rct.kp"),
    (["--controller", "rct", "--set", "rct.kp=2"], "rct.kp"),
    (["--set", "rct.lr=0.1"], "rct.lr: set, but controller = 'pd'"),
    (["--set", "step.speed=0.2"], "step.speed: set, but scenario = 'circle'"),
    (["--set", "plugin.compensator.gain=1"], "plugin.compensator.gain"),
    (["--controller", "nosuchmodule:X"], "controller: cannot load plug-in 'nosuchmodule:X'"),
    (["--controller", "services.ground.core:GroundCore"], "has no step method"),
    (["--set", "onboard.q=[1, 1]"], "q must be 6"),
    (["--set", "onboard.r=0"], "r must be a positive"),
    (["--set", "circle.period=-4"], "circle: period"),
])
def test_an_option_that_would_be_ignored_or_is_bad_fails_at_start_naming_it(args, needle, capsys):
    assert launch_main(["circle", "--in-process", "--duration", "1", *args]) == 2
    assert needle in capsys.readouterr().err


def test_rct_kp_follows_the_onboard_and_the_summary_says_so():
    opts = build({"scenario": "circle", "controller": "rct", "onboard": {"kp": 1.5}})
    assert opts.rct.kp == 1.5 and opts.to_tree()["rct"]["kp"] == 1.5
    assert build(opts.to_tree()) == opts  # the mesh services rebuild the same options from options.json
    build({"scenario": "circle", "controller": "rct", "onboard": {"kp": 1.5}, "rct": {"kp": 1.5}})


def test_path_parameters_and_lqr_weights_are_used():
    big = fly(scenario="circle", circle={"diameter": 3.0, "period": 200.0})
    t = big["t"]
    w = 2 * math.pi / 200.0
    assert np.allclose(big["x_d"], 1.5 * np.sin(w * t)) and np.allclose(big["y_d"], 1.5 * (1 - np.cos(w * t)))
    k = {r: build({"scenario": "circle", "onboard": {"r": r}}).make_part("onboard").design.K
         for r in (10.0, 1.0)}
    assert not np.allclose(k[10.0], k[1.0])
    q = build({"scenario": "circle", "onboard": {"q": [1, 1, 0.1, 0.1, 5, 5]}}).make_part("onboard")
    assert np.diag(q.design.Q).tolist() == [1, 1, 0.1, 0.1, 5, 5]


def test_figure_eight_velocity_and_acceleration_are_the_derivatives():
    p = FigureEight(length=2.0, period=100.0)
    assert p.sample(0.0)[0] == (0.0, 0.0, 0.0)
    h = 1e-4
    for t in (3.0, 27.0, 61.0):
        (x0, v0, a0), (x1, v1, _) = p.sample(t), p.sample(t + h)
        assert np.allclose(np.subtract(x1, x0) / h, v0, atol=1e-5)
        assert np.allclose(np.subtract(v1, v0) / h, a0, atol=1e-5)
    xs = [p.sample(t)[0] for t in np.linspace(0, 100, 401)]
    assert max(x for x, _, _ in xs) == pytest.approx(1.0) and max(y for _, y, _ in xs) == pytest.approx(0.5)


def test_waypoints_from_csv(tmp_path):
    f = tmp_path / "wp.csv"
    f.write_text("t,x,y\n0,0,0\n10,1,0\n20,1,2\n")
    p = Waypoints(str(f))
    assert p.duration == 20.0
    assert p.sample(5.0) == ((0.5, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert p.sample(15.0)[0] == (1.0, 1.0, 0.0) and p.sample(99.0)[0] == (1.0, 2.0, 0.0)
    s = fly(scenario="waypoints", waypoints={"file": str(f)})
    assert s["x_d"][-1] == pytest.approx(0.598)  # t = 5.98 s
    f.write_text("t,x,y\n0,0,0\n0,1,0\n")
    with pytest.raises(OptionError, match="waypoints: file: .* times must increase"):
        build({"scenario": "waypoints", "waypoints": {"file": str(f)}})
    with pytest.raises(OptionError, match="waypoints: file"):
        build({"scenario": "waypoints"})
