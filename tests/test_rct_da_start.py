"""rct-da's start (issue 19): the preview timed by the ground's clock until the link's clocks are known, and the
prediction flown only once it has been scored right. In-process runs, short."""
import pytest

from services.inprocess import run
from services.options import OptionError, build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

OLD = {"skill_start": 1.0, "skill_warmup": 0.0, "late_path": False, "own_clock_start": False}  # before the fix
STEP_5S = {"scenario": "step", "duration": 25.0, "link": {"delay": 5.0}, "disturbance_model": "vibration"}


def fly(tree, controller, **rct_da):
    return run(build({**tree, "controller": controller, **({"rct_da": rct_da} if rct_da else {})}))


@pytest.fixture(scope="module")
def step_5s():
    return {name: fly(STEP_5S, c, **sets) for name, c, sets in
            (("pd", "pd", {}), ("rct-da", "rct-da", {}), ("old", "rct-da", OLD))}


def test_the_step_at_5s_each_way_is_no_worse_than_pd(step_5s):
    """The step's ramp starts at 5 s, when the first fix reaches the ground. Until a fix echoes a path message (at
    10 s) the estimator knows only the up delay and splits it into a clock offset and a delay (2.5 s each): before
    the fix the preview was timed by that guess, flown late or thrown away as older than what flew, and the path
    stood still (59.8 cm against PD's 47.2 in x). Timed by the ground's own clock, the ramp is flown."""
    e = {k: v[0]["error_cm"] for k, v in step_5s.items()}
    for axis in "xy":
        assert e["rct-da"][axis]["max"] <= e["pd"][axis]["max"], (axis, e)
    assert e["old"]["x"]["max"] > 1.2 * e["pd"]["x"]["max"], e  # the test fails on the old law


def test_the_prediction_is_earned_then_flown_whole_with_the_vibration():
    """g starts at 0 (skill_start) and gives way to the scores over skill_warmup (3 s): with the vibration, whose
    prediction is right, it is near 1 after 20 s. The old law started at 1 and stays there."""
    tree = {"scenario": "circle", "duration": 20.0, "link": {"delay": 0.5}, "disturbance_model": "vibration"}
    summary = fly(tree, "rct-da")[0]
    assert min(summary["rct"]["skill"]) >= 0.95 and min(summary["rct"]["skill_min"]) >= 0.9, summary["rct"]
    assert summary["error_cm"]["x"]["max"] <= 1.5, summary["error_cm"]  # 1.21 cm, against PD's 15


def test_bad_start_options_name_the_field():
    with pytest.raises(OptionError, match="rct_da: skill_warmup must be >= 0"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"skill_warmup": -1.0}})
    with pytest.raises(OptionError, match="rct_da: own_clock_start must be true or false"):
        build({"scenario": "step", "controller": "rct-da", "rct_da": {"own_clock_start": 1}})
