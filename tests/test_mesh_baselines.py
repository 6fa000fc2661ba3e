"""The new parts on the mesh of real processes equal the in-process loop (1e-9 m) over a delayed, lossy link:
the wind field plus Dryden turbulence with lqi flying its onboard mission, and dob under the paper's vibration."""
import numpy as np
import pytest

from services.inprocess import run as run_inprocess
from services.mesh_run import run_mesh
from services.options import build


@pytest.mark.parametrize("parts", [
    {"disturbance_model": "wind-field+turbulence", "onboard_controller": "lqi", "onboard": {"path": "mission"}},
    {"disturbance_model": "vibration", "onboard_controller": "dob"},
], ids=["wind-turbulence-lqi-mission", "vibration-dob"])
def test_the_new_parts_on_the_mesh_equal_in_process(parts, tmp_path):
    tree = {"scenario": "circle", "duration": 4.0, "seed": 3, "controller": "rct",
            "link": {"delay": 0.2, "jitter": 0.05, "loss": 10.0}, **parts}
    out = str(tmp_path)
    summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    ref_summary, ref = run_inprocess(build(tree))
    for name in ("x", "y", "z", "vx", "vy", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
    assert summary["link"] == ref_summary["link"] and ref_summary["link"]["up"]["dropped"] > 0
    assert np.max(np.abs(ref["cn_x"])) > 0  # the ground's compensation was flown
