"""The disturbances (docs/disturbances.md): the state-aware Protocol, the wind field, and their options."""
import numpy as np
import pytest

import services
from services import parts
from services.launch import main as launch_main
from services.options import build
from services.plant.disturbance import Disturbance, DisturbanceConfig
from services.plant.wind import WindField, WindFieldConfig
from services.state import State

SHORT = dict(duration=4.0)


def wind(**table):
    return build({"scenario": "circle", "disturbance_model": "wind-field", "wind_field": table}) \
        .make_part("disturbance")


def state(x, y, rest):
    return State(x, y, *rest)


def test_the_wind_field_depends_on_position_alone():
    field = wind()
    gen = np.random.default_rng(7)
    for x, y in gen.uniform(-5, 5, (50, 2)):
        a = field.sample(0.0, state(x, y, gen.normal(size=10)))
        b = field.sample(float(gen.uniform(0, 1e4)), state(x, y, gen.normal(size=10)))
        assert a == b and a[2] == 0.0  # the same force at the same place, whatever the time, attitude or speed
    pts = gen.uniform(-20, 20, (4000, 2))
    f = np.array([field.at(x, y) for x, y in pts])
    assert np.allclose(f.std(axis=0), 0.22, rtol=0.15)  # it does vary over space: its rms is the amplitude
    assert wind(amplitude=0.0).sample(3.0, state(0.3, 0.1, [0] * 10)) == (0.0, 0.0, 0.0)


def test_the_wind_field_is_seeded_and_its_wavelength_sets_its_scale():
    assert WindField(WindFieldConfig(), 0).at(0.3, 0.2) != WindField(WindFieldConfig(), 1).at(0.3, 0.2)
    big, small = WindField(WindFieldConfig(wavelength=10.0), 0), WindField(WindFieldConfig(wavelength=1.0), 0)
    assert np.allclose(big.at(3.0, 4.0), small.at(0.3, 0.4), atol=1e-12)  # the same modes, scaled in space


class Spy:
    """The built-in wind field, recording what the plant gives it."""

    def __init__(self):
        self.inner = wind()
        self.seen = []

    def sample(self, t, state):
        self.seen.append((t, state))
        return self.inner.sample(t, state)


def test_the_plant_samples_the_disturbance_with_its_state_each_step():
    spy = Spy()
    flown = services.simulate("circle", disturbance=spy, **SHORT)
    named = services.fly("circle", disturbance_model="wind-field", **SHORT)
    assert all(np.array_equal(flown.arrays[k], named.arrays[k]) for k in named.arrays)
    ts = [t for t, _ in spy.seen]
    assert len(ts) == 400 and np.allclose(np.diff(ts), 0.01)  # once per plant step, in time order
    assert all(isinstance(s, State) for _, s in spy.seen)
    x = flown.arrays["x"]
    assert [s.x for _, s in spy.seen[::2]] == list(x)  # the state at the start of each tick's first step
    assert not np.array_equal(x, services.fly("circle", no_disturbance=True, **SHORT).arrays["x"])


def test_the_dryden_force_has_the_models_spectrum():
    from scipy.signal import welch

    gust = build({"scenario": "circle", "disturbance_model": "turbulence", "seed": 0}).make_part("disturbance")
    dt, n = 0.01, 2 ** 16  # 11 min of gusts, about 55 of their 12 s correlation times
    force = np.array([gust.sample(i * dt, None)[:2] for i in range(n)]).T
    f, measured = welch(force, fs=1 / dt, nperseg=2 ** 13)
    pu, pv = gust.dryden.psd(2 * np.pi * f)  # per rad/s, one-sided; Welch gives per Hz: times 2 pi
    model = 2 * np.pi * np.array([pu * gust.drag[0] ** 2, pv * gust.drag[1] ** 2])
    edges = np.geomspace(0.03, 3.0, 7)  # Hz: from near the gusts' corner (0.013 Hz) to far above it
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        ratio = measured[:, band].mean(axis=1) / model[:, band].mean(axis=1)
        assert np.all((ratio > 0.7) & (ratio < 1.43)), (lo, hi, ratio)  # each band within a factor 1.43
    assert gust.drag[0] > 0.05 and gust.drag[1] > 0.1  # 1/s, from the model's fuselage drag areas
    other = build({"scenario": "circle", "disturbance_model": "turbulence", "seed": 1}).make_part("disturbance")
    assert other.sample(0.0, None) != build({"scenario": "circle", "disturbance_model": "turbulence"}) \
        .make_part("disturbance").sample(0.0, None)  # seeded from the run's seed


def test_a_sum_of_disturbances_adds_them_each_from_its_own_table():
    opts = build({"scenario": "circle", "disturbance_model": "vibration+wind-field", "wind_field": {"wavelength": 2.0},
                  "disturbance": {"amp_x": 0.1}})
    both = opts.make_part("disturbance")
    vib, field = Disturbance(DisturbanceConfig(amp_x=0.1), 0, 0.01), WindField(WindFieldConfig(wavelength=2.0), 0)
    for t, x, y in ((0.0, 0.0, 0.0), (30.0, 0.4, -0.2), (99.0, 1.0, 2.0)):
        s = state(x, y, [0] * 10)
        assert both.sample(t, s) == tuple(a + b for a, b in zip(vib.sample(t), field.sample(t, s)))
    assert build(opts.to_tree()) == opts  # the mesh services rebuild the same options



def test_the_turbulence_alone_is_the_turbulence_inside_a_sum_bit_for_bit():
    """ILC's oracle (docs/disturbances.md) is the same run with disturbance_model = "turbulence" instead of
    "wind-field+turbulence": each term draws from its own seeded stream, so the gusts are the same, step by step."""
    def part(name):
        return build({"scenario": "circle", "disturbance_model": name, "seed": 5}).make_part("disturbance")

    alone, both, field = part("turbulence"), part("wind-field+turbulence"), part("wind-field")
    gen = np.random.default_rng(3)
    for i in range(5000):  # past the gusts' first block of noise (4096 steps)
        s = state(*gen.uniform(-2, 2, 2), gen.normal(size=10))
        gust, summed = alone.sample(i * 0.01, None), both.sample(i * 0.01, s)
        assert summed == tuple(w + g for w, g in zip(field.sample(i * 0.01, s), gust)), i

class TimeOnly:
    def sample(self, t):
        return (0.1, 0.0, 0.0)


def test_a_disturbance_written_for_sample_t_still_flies():
    part = parts.with_state(TimeOnly())
    assert part.sample(1.0, None) == (0.1, 0.0, 0.0)
    assert parts.with_state(wind()).__class__ is WindField  # a (t, state) part is taken as it is


@pytest.mark.parametrize("args, needle", [
    (["--set", "disturbance_model='wind'"], "disturbance_model: unknown 'wind'"),
    (["--set", "disturbance_model='wind-field'", "--set", "wind_field.wavelength=0"], "wind_field: wavelength"),
    (["--set", "disturbance_model='wind-field'", "--set", "wind_field.amplitude=-0.1"], "wind_field: amplitude"),
    (["--set", "wind_field.amplitude=0.1"], "wind_field.amplitude: set, but disturbance_model = 'vibration'"),
    (["--set", "disturbance_model='wind-field+gale'"], "disturbance_model: unknown 'gale'"),
    (["--set", "disturbance_model='turbulence+turbulence'"], "disturbance_model: 'turbulence+turbulence': name each"),
    (["--set", "disturbance_model='turbulence'", "--set", "turbulence.altitude=0.5"], "turbulence: altitude"),
    (["--set", "disturbance_model='turbulence'", "--set", "turbulence.wind_speed=-1"], "turbulence: wind_speed"),
])
def test_a_bad_disturbance_option_fails_at_start_naming_it(args, needle, capsys):
    assert launch_main(["circle", "--in-process", "--duration", "1", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
