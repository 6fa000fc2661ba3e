"""ILC on the mesh of real processes: it equals the in-process loop to 1e-9 m with its maps learnt and flown."""
import numpy as np

from services.mesh_run import run_mesh
from services.options import build

from test_ilc import PERIOD, TREE


def test_ilc_mesh_equals_in_process_to_1e_9(tmp_path, reference):
    """Three laps over a lossy link: the map is flown from the second, the correction K is learnt from the second's
    second half and flown in the third (kernels: the mesh's code in process too)."""
    tree = {**TREE, "duration": 3 * PERIOD, "seed": 3, "kernels": "python",
            "link": {"delay": 0.3, "jitter": 0.1, "loss": 10.0}, "ilc": {**TREE["ilc"], "k_after": 0.5}}
    out = str(tmp_path)
    summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    ref_summary, ref = reference(tree)
    for name in ("x", "y", "z", "vx", "vy", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
    assert summary["link"] == ref_summary["link"] and ref_summary["link"]["up"]["dropped"] > 0
    learnt = ref_summary["rct"]["ilc"]["map"]
    assert np.max(np.abs(learnt["m"])) > 0.01 and np.max(np.abs(learnt["k"])) > 0.001
