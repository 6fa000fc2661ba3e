"""The compiled kernels (services/jit.py) against their plain-Python and torch originals: the plant's RK4 gives the
same bits, RCT's and rct-da's differ in the last bits only (the sums run in another order than torch's bmm and
numpy's BLAS products: rct-da's loop model and delay estimator, which pi-smith and ilc share)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from services import jit
from services.inprocess import run
from services.options import OptionError, build

FLIGHT = {"scenario": "circle", "duration": 30.0}  # long enough for the network to learn a 1 cm compensation


# The down link cut for 2 s: the onboard's compiled steady tick hands over to the failsafe and back.
CUT = {"link": {"down": {"outages": [[10.0, 12.0]]}}}


@pytest.fixture(scope="module", params=["pd", "rct", "rct-da", "pi-smith", "pd wind-field+turbulence", "pd cut",
                                        "pd wind-field"])
def pair(request):
    controller, _, dist = request.param.partition(" ")  # a disturbance that reads the state, one that does not
    extra = CUT if dist == "cut" else {"disturbance_model": dist} if dist else {}
    ran = {k: run(build({**FLIGHT, **extra, "controller": controller, "kernels": k}))[1]
           for k in ("compiled", "python")}
    jit.enable(False)  # as a process that has flown nothing yet: later tests build torch RCTs
    return request.param, ran["compiled"], ran["python"]


def test_compiled_flight_equals_the_plain_one(pair):
    controller, compiled, python = pair
    controller = controller.split()[0]
    worst = max(float(np.max(np.abs(compiled[name] - python[name]))) for name in python)
    if controller == "pd":  # the plant and the controller alone: the same operations in the same order
        assert all(np.array_equal(compiled[name], python[name]) for name in python)
    else:
        assert worst <= 1e-12
    assert np.max(np.abs(python["cn_x"])) > (0.01 if controller != "pd" else -1)  # the compensator did act


def test_kernels_option_is_checked_at_start():
    with pytest.raises(OptionError, match="kernels: unknown 'fast'"):
        build({"scenario": "circle", "kernels": "fast"})
    assert jit.wanted("auto", "in-process") and not jit.wanted("auto", "mesh") and jit.wanted("compiled", "mesh")


@pytest.mark.parametrize("cfg", [{}, {"form": "coupled"}, {"activation": "sigmoid", "normalised": False},
                                 {"activation": "relu", "update_every": 3}, {"max_output": 0.02}])
def test_compiled_rct_follows_the_torch_one_in_every_form(cfg):
    import math

    from services.ground.rct import RCT, RCTConfig

    nets = {}
    for on in (False, True):
        jit.enable(on)
        nets[on] = RCT(RCTConfig(**cfg), seed=3)
    jit.enable(False)
    w, R = 2 * math.pi / 40.0, 0.75
    worst = 0.0
    for k in range(300):
        s, c = math.sin(w * k * 0.1), math.cos(w * k * 0.1)
        args = ([R * s, R - R * c], [R * w * c, R * w * s], [-R * w * w * s, R * w * w * c], [0.1 * c, -0.05 * s],
                [0.01 * s, 0.02 * c])
        (a, ad), (b, bd) = nets[False].step(*args), nets[True].step(*args)
        worst = max(worst, float(np.max(np.abs(a - b))), float(np.max(np.abs(ad - bd))))
    assert nets[True].updates == nets[False].updates > 0
    assert np.max(np.abs(nets[False].weights())) > 0.01 and worst <= 1e-12
    assert np.max(np.abs(nets[True].weights() - nets[False].weights())) <= 1e-12


def test_the_fused_plant_tick_flies_as_the_plain_plant():
    """The whole tick in one call (plant/kernel.py tick_into): the same bits as the Python plant, with the
    vibration on and off, and a non-finite command refused with the plain plant's error."""
    from services.messages import Cmd
    from services.plant.core import make_plant

    for dist in ({}, {"enabled": False}, {"ramp_s": 0.0, "freq": 0.5}):
        plants = {}
        for k in ("compiled", "python"):
            plants[k] = make_plant(build({"scenario": "circle", "kernels": k, "disturbance": dist}))
        assert plants["compiled"]._stepper.tick is not None and plants["python"]._stepper is None
        for i in range(300):  # 6 s of a command that saturates lat and lon for a while
            cmd = Cmd(stamp_ns=0, seq=0, lat=0.3 * math.sin(0.05 * i), lon=-0.2, col=0.1, ped=0.05 * math.cos(i))
            for plant in plants.values():
                plant.advance(cmd)
        assert plants["compiled"].state == plants["python"].state
        assert abs(plants["python"].state.x) > 0.1  # it flew somewhere
    with pytest.raises(ValueError, match="col must be finite"):  # a Cmd refuses it: a stand-in with its fields
        plants["compiled"].advance(SimpleNamespace(lat=0.0, lon=0.0, col=math.nan, ped=0.0))
    jit.enable(False)


@pytest.mark.parametrize("delay", [0, 2, 3])
def test_the_compiled_controller_gives_the_plain_ones_bits(delay):
    """lqr_pd_law compiled and plain, over random states and references (some beyond v_max, headings past pi)."""
    from services.onboard.controller import OnboardController, Reference

    plain, compiled = OnboardController(delay=delay), OnboardController(delay=delay)
    compiled.compile()
    rng = np.random.default_rng(delay)
    for _ in range(500):
        s = tuple((rng.normal(0.0, 0.3, 12) * (1, 1, 1, 2, 2, 1, 0.3, 0.3, 8, 1, 1, 1)).tolist())
        ref = Reference(*rng.normal(0.0, 1.0, 9).tolist())
        assert compiled.command(s, ref) == plain.command(s, ref)
    assert compiled._in_flight.tolist() == plain._in_flight and len(plain._in_flight) == 2 * delay


def test_the_compiled_hypot_gives_pythons_bits():
    """controller.py_hypot compiled against math.hypot (CPython's own algorithm, not libm's), over magnitudes
    from subnormal to 1e6, and at zero, infinity and NaN."""
    from services.onboard.controller import py_hypot

    hypot = jit.compiled(py_hypot)
    rng = np.random.default_rng(5)
    n = 20000
    a = (rng.normal(size=n) * 10.0 ** rng.integers(-8, 7, n)).tolist()
    b = (rng.normal(size=n) * 10.0 ** rng.integers(-8, 7, n)).tolist()
    special = [0.0, -0.0, 5e-324, 1e-310, 1.0, math.inf, -math.inf]
    pairs = list(zip(a, b)) + [(x, y) for x in special for y in special + [3.0]]
    got = [hypot(x, y) for x, y in pairs]
    want = [math.hypot(x, y) for x, y in pairs]
    assert [g for g, w in zip(got, want) if g != w] == []
    assert math.isnan(hypot(math.nan, 1.0)) and hypot(math.nan, math.inf) == math.inf
    assert sum(x != y for x, y in zip(np.hypot(a, b).tolist(), want[:n])) > 0  # libm's is not Python's here


def test_the_onboard_flies_its_steady_tick_compiled():
    """Where the kernels are compiled, the paper's onboard flies the steady tick in one call (core.fuse); with
    sensors, the mission on board or another controller it keeps the plain tick."""
    from services.onboard.core import make_onboard

    fused = {k: make_onboard(build({"scenario": "circle", "kernels": k}))._fused is not None
             for k in ("compiled", "python")}
    noisy = make_onboard(build({"scenario": "circle", "kernels": "compiled", "sensors": {"gps_std": 0.5}}))
    jit.enable(False)
    assert fused == {"compiled": True, "python": False} and noisy._fused is None
