"""Process-to-core placement (services/mesh/placement.py): the plan, and a lockstep run whose services really ran
their loop on the planned cores with the flight unchanged."""
import os

import pytest

from services.inprocess import run as run_inprocess
from services.mesh import placement
from services.mesh_run import run_mesh
from services.options import OptionError, build

NAMES = ["logger", "ground", "onboard", "plant"]


def test_the_pair_shares_a_core_and_the_ground_starts_alone():
    start, loop = placement.plan(NAMES, [0, 1], "ground")
    assert loop == {"plant": {0}, "onboard": {0}, "ground": {1}, "logger": {1}}
    assert start == {"ground": {0}, "plant": {1}, "onboard": {1}, "logger": {1}}
    assert placement.plan(NAMES, [0, 1]) == ({}, loop)  # nobody with a long start-up: the OS spreads them
    _, loop4 = placement.plan(NAMES, [2, 3, 5, 7])
    assert loop4 == {"plant": {2}, "onboard": {2}, "logger": {3}, "ground": {5}}


def test_one_cpu_pins_nothing():
    assert placement.plan(NAMES, [0], "ground") == ({}, {})


def test_cpus_argument_is_checked():
    assert placement.parse("0+3") == {0, 3} and placement.parse(None) is None
    for bad in ("a", "0+-1", "1,2"):
        with pytest.raises(ValueError, match="--cpus"):
            placement.parse(bad)


def test_placement_is_an_option_of_mesh_runs_only():
    with pytest.raises(OptionError, match="placement"):
        build({"scenario": "step", "placement": "cores"})
    with pytest.raises(OptionError, match="placement"):
        build({"scenario": "step", "placement": "off"})  # in process: nothing to place


@pytest.mark.skipif(len(placement.available()) < 2, reason="needs two CPUs")
@pytest.mark.parametrize("mode", ["auto", "off"])
def test_a_placed_run_flies_on_the_planned_cores_as_the_reference(tmp_path, mode):
    tree = {"scenario": "circle", "controller": "rct", "duration": 3.0}
    out = str(tmp_path)
    summary, _ = run_mesh(build({**tree, "mode": "mesh", "out": out, "placement": mode}), out, quiet=True)
    ref, _ = run_inprocess(build({**tree, "kernels": "python"}))  # the mesh's code: no compiled RCT step
    assert summary["error_cm"] == ref["error_cm"]
    cpus = placement.available()
    _, plan = placement.plan(NAMES, cpus)
    for name in NAMES:
        ran_on = summary["services"][name]["cpus"]  # every thread of the service
        assert ran_on == (sorted(plan[name]) if mode == "auto" else cpus), name
    assert set(summary["timeline"]) == set(NAMES)
    for marks in summary["timeline"].values():
        assert list(marks.values()) == sorted(marks.values())  # phases in order, from the spawn to the exit
