"""The Python API (services/api.py): fly == the launcher's run, parts as objects, load == the Flight that made it,
the mesh == in process, bad keywords named, a cheap `import services`, and the docs example runs."""
import json
import os
import runpy
import shutil
import subprocess
import sys

import numpy as np
import pytest

import services
from services import parts
from services.ground.trajectory import Circle
from services.inprocess import SERIES
from services.launch import main as launch_main
from services.logger.reader import LogFileError
from services.options import OptionError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHORT = {"duration": 2.0}
MESH = {"controller": "rct", "delay": 0.2, "seed": 3, **SHORT}  # the compensation crosses both links


def same(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a)


def npz(run_dir) -> dict:
    with np.load(os.path.join(run_dir, "timeseries.npz")) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def mesh_flight():
    flight = services.fly("circle", mesh=True, **MESH)  # no out: a temporary run directory
    yield flight
    shutil.rmtree(flight.run_dir, ignore_errors=True)


def test_import_services_loads_no_heavy_library():
    code = ("import sys, services, services.api; services.fly; "
            "print([m for m in ('torch', 'zenoh', 'pandas', 'matplotlib') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": ROOT}).stdout
    assert out.strip() == "[]"


def test_fly_is_the_launchers_in_process_run(tmp_path):
    cli, api = str(tmp_path / "cli"), str(tmp_path / "api")
    assert launch_main(["circle", "--controller", "rct", "--delay", "0.2", "--duration", "2", "--seed", "3",
                        "--set", "rct.hidden=8", "--in-process", "--out", cli]) == 0
    flight = services.fly("circle", controller="rct", delay=0.2, duration=2, seed=3, rct={"hidden": 8}, out=api)
    assert same(flight.arrays, npz(cli))
    with open(os.path.join(cli, "summary.json")) as f:
        summary = json.load(f)
    assert flight.error_cm == summary["error_cm"]
    summary["options"]["out"] = api
    assert json.loads(json.dumps(flight.summary["options"])) == summary["options"]
    assert list(flight.series.columns) == list(SERIES)
    assert np.array_equal(flight.series["cn_x"].to_numpy(), flight.arrays["cn_x"])
    back = services.load(api)  # written where asked, and read back
    assert same(back.arrays, flight.arrays) and back.summary["error_cm"] == flight.error_cm


@pytest.mark.parametrize("keywords, flags", [
    ({"delay": -1.0}, ["--delay", "-1"]),
    ({"seed": -1}, ["--seed", "-1"]),
    ({"set": {"rct.lr": 0.1}}, ["--set", "rct.lr=0.1"]),  # pd does not use [rct]
    ({"rct": {"lr": 0.1}}, ["--set", "rct.lr=0.1"]),
    ({"clock": "moon"}, ["--clock", "moon"]),
])
def test_a_bad_keyword_fails_at_once_with_the_launchers_message(keywords, flags, capsys):
    with pytest.raises(OptionError) as exc:
        services.fly("circle", **keywords)
    assert launch_main(["circle", "--in-process", *flags]) == 2
    assert capsys.readouterr().err.strip() == f"error: {exc.value}"


def test_an_unknown_keyword_or_a_bad_object_is_named():
    with pytest.raises(OptionError, match="dealy"):
        services.fly("circle", dealy=1.0)
    with pytest.raises(OptionError, match="mode"):
        services.fly("circle", mode="mesh")
    with pytest.raises(OptionError, match=r"compensator: .* has no step"):
        services.simulate("circle", object())
    with pytest.raises(OptionError, match="compensator: an object flies in process only"):
        services.simulate("circle", Offset(0.0), mesh=True)
    with pytest.raises(OptionError, match="compensator: given twice"):
        services.simulate("circle", Offset(0.0), controller="rct")


class Offset:
    def __init__(self, dx):
        self.dx = dx

    def step(self, now, fix):
        return (self.dx, 0.0), (0.0, 0.0)


class BigCircle:
    duration = 400.0

    def __init__(self):
        self.circle = Circle(diameter=3.0)

    def sample(self, t):
        return self.circle.sample(t)


class Calm:
    def sample(self, t):
        return (0.0, 0.0, 0.0)


def test_simulate_flies_the_users_objects():
    pd = services.fly("circle", **SHORT)
    assert same(services.simulate("circle", Offset(0.0), **SHORT).arrays, pd.arrays)  # zero flies PD exactly
    moved = services.simulate("circle", Offset(0.05), **SHORT)
    assert moved.arrays["cn_x"][-1] == 0.05 and not same(moved.arrays, pd.arrays)
    assert moved.summary["controller"] == "<Offset>"
    assert same(services.simulate(BigCircle(), **SHORT).arrays,
                services.fly("circle", circle={"diameter": 3.0}, **SHORT).arrays)
    assert same(services.simulate("circle", disturbance=Calm(), **SHORT).arrays,
                services.fly("circle", no_disturbance=True, **SHORT).arrays)
    assert not any(name.startswith("<") for kind in parts.REGISTRY.values() for name in kind)  # one flight only


def test_the_mesh_flight_equals_in_process_and_loads_back_the_same(mesh_flight):
    ref = services.fly("circle", **MESH)
    assert mesh_flight.summary["mode"] == "mesh" and mesh_flight.summary["status"] == "completed"
    assert list(mesh_flight.arrays) == list(ref.arrays)
    for k in ref.arrays:
        assert np.allclose(mesh_flight.arrays[k], ref.arrays[k], rtol=0, atol=1e-9), k
    from_dir = services.load(mesh_flight.run_dir)
    from_log = services.load(os.path.join(mesh_flight.run_dir, "run.mcap"))
    for loaded in (from_dir, from_log):
        assert same(loaded.arrays, mesh_flight.arrays)
        assert loaded.error_cm == mesh_flight.error_cm and loaded.run_dir == mesh_flight.run_dir
    assert from_dir.summary == json.loads(json.dumps(mesh_flight.summary))
    assert from_log.summary["run_id"] == mesh_flight.summary["run_id"] and from_log.summary["faults"] == []


def test_load_names_a_directory_without_a_run(tmp_path):
    with pytest.raises(LogFileError, match=str(tmp_path)):
        services.load(str(tmp_path))


def test_the_first_flight_example_runs_and_both_compensators_beat_pd(tmp_path, monkeypatch):
    monkeypatch.setenv("ROTORLINK_EXAMPLE_DURATION", "10")
    monkeypatch.setenv("ROTORLINK_EXAMPLE_OUT", str(tmp_path))
    g = runpy.run_path(os.path.join(ROOT, "docs", "examples", "first_flight.py"))
    assert os.path.getsize(tmp_path / "first_flight.png") > 10_000
    pd = g["pd_flight"].error_cm
    for flight in (g["rct_flight"], g["mine"]):
        assert flight.summary["sim_s"] == pytest.approx(10.0)
        for axis in "xy":
            assert flight.error_cm[axis]["rms"] < 0.6 * pd[axis]["rms"]
