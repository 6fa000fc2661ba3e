import math

import numpy as np
import pytest

from services import messages, reports
from services.plant.core import PlantCore
from services.plant.disturbance import Disturbance, DisturbanceConfig
from services.plant.model import Helicopter
from services.plant.params import XCellParams
from services.state import State, state_of

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time


@pytest.fixture(scope="module")
def heli():
    return Helicopter()


def test_hover_trim_is_an_equilibrium(heli):
    state, controls = heli.trim()
    d = heli.derivative(state, controls)
    assert max(abs(v) for v in d) < 1e-6
    # and it stays put when flown open loop for a second
    s = state
    for _ in range(100):
        s = heli.step(s, controls)
    assert max(abs(v) for v in s[:6]) < 1e-6


@pytest.mark.parametrize("index", [9, 10], ids=["roll rate p", "pitch rate q"])
def test_body_rates_decay_on_their_own(heli, index):
    state, controls = heli.trim()
    s = list(state)
    s[index] = 0.5
    for _ in range(30):  # 0.3 s, about 5 flapping time constants
        s = heli.step(s, controls)
    assert abs(s[index]) < 0.05


def test_forward_cyclic_accelerates_forward(heli):
    state, (lat, lon, col, ped) = heli.trim()
    # With eq. (8) as printed, forward stick is negative lon (docs/model.md §2).
    s = state
    for _ in range(20):
        s = heli.step(s, (lat, lon - 0.02, col, ped))
    assert s[3] > 0.01  # u grows forward
    d = heli.derivative(state, (lat, lon - 0.02, col, ped))
    assert d[3] > 0
    # and right cyclic (negative lat in the paper's convention) accelerates right
    d = heli.derivative(state, (lat - 0.02, lon, col, ped))
    assert d[4] > 0


def test_more_collective_climbs(heli):
    state, (lat, lon, col, ped) = heli.trim()
    assert heli.derivative(state, (lat, lon, col + 0.01, ped))[5] < 0  # w' < 0 is up in NED


def test_saturation_clips_and_names_bad_commands(heli):
    assert heli.saturate((1.0, -1.0, 0.5, -0.5)) == [0.096, -0.096, 0.183, -0.38]
    with pytest.raises(ValueError, match="lon must be finite"):
        heli.saturate((0.0, float("nan"), 0.0, 0.0))
    with pytest.raises(ValueError, match="col must be finite"):
        heli.step([0.0] * 12, (0.0, 0.0, float("inf"), 0.0))


def test_impossible_parameters_are_named():
    with pytest.raises(ValueError, match="m must be positive"):
        XCellParams(m=-1.0)
    with pytest.raises(ValueError, match="unknown plant parameter"):
        XCellParams().replace(mass=3.0)
    with pytest.raises(ValueError, match="cannot hover"):
        Helicopter(XCellParams(m=40.0)).trim()
    with pytest.raises(ValueError, match="plant step dt"):
        Helicopter(dt=-0.01)


def test_stiffness_number_matches_the_model_notes():
    p = XCellParams()
    assert p.I_beta == pytest.approx(0.032, abs=0.001)
    assert p.S_beta == pytest.approx(0.12, abs=0.005)
    assert p.v_induced_hover == pytest.approx(4.2, abs=0.05)


def test_disturbance_is_seeded_and_ramps_in():
    cfg = DisturbanceConfig()
    a = [Disturbance(cfg, 7, 0.01).sample(t) for t in np.arange(0, 300, 0.5)]
    b = [Disturbance(cfg, 7, 0.01).sample(t) for t in np.arange(0, 300, 0.5)]
    c = [Disturbance(cfg, 8, 0.01).sample(t) for t in np.arange(0, 300, 0.5)]
    assert a == b and a != c
    assert a[0] == (0.0, 0.0, 0.0)
    peak = max(abs(s[0]) for s in a)
    assert peak == pytest.approx(cfg.amp_x, rel=0.05)
    assert Disturbance(DisturbanceConfig(enabled=False), 7, 0.01).sample(100.0) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="amp_x"):
        DisturbanceConfig(amp_x=-1.0)


def test_noise_part_is_band_limited_and_seeded():
    cfg = DisturbanceConfig(amp_x=0.0, amp_y=0.0, noise_std=0.2, ramp_s=0.0)
    d = Disturbance(cfg, 1, 0.01)
    x = np.array([d.sample(i * 0.01)[0] for i in range(100_000)])
    assert np.std(x) == pytest.approx(0.2, rel=0.25)
    assert abs(np.corrcoef(x[:-100], x[100:])[0, 1] - math.exp(-1 / 5)) < 0.1  # 1 s lag, tau 5 s



def test_the_state_is_one_typed_definition_the_pose_and_the_report_carry(heli):
    plant = PlantCore(heli, DisturbanceConfig(), seed=1, dt=0.02)
    for _ in range(25):  # half a second of vibration: every state moves off trim
        plant.advance(plant.hold_command())
    s = plant.state
    assert isinstance(s, State) and s.theta == s[7] and s.r == s[11]
    pose = messages.decode("pose", messages.encode(plant.pose()))
    assert state_of(pose) == tuple(s)  # the message carries the state field by field, in its order
    assert reports.PLANT_COLUMNS[1:13] == State._fields
