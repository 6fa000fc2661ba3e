"""rct-da on the mesh of real processes equals the in-process loop (1e-9 m) over a link with jitter, loss,
duplicates and skewed clocks, with noisy, late GPS and IMU; the delay estimate is published and logged."""
import json
import os

import numpy as np

from services import graph
from services.inprocess import Observer
from services.inprocess import run as run_inprocess
from services.logger.reader import iter_records
from services.mesh_run import run_mesh
from services.options import build

SENSORS = {"gps_std": 0.02, "gps_vel_std": 0.01, "gps_latency": 0.1, "gps_dropout": 5.0, "att_std": 0.002,
           "rate_std": 0.01}
LINK = {"delay": 0.3, "jitter": 0.1, "loss": 10.0, "duplicate": 2.0, "up": {"delay": 0.4},
        "clock_offset": 0.5, "clock_drift_ppm": 100.0}


def test_rct_da_mesh_equals_in_process_to_1e_9(tmp_path):
    tree = {"scenario": "circle", "controller": "rct-da", "duration": 12.0, "seed": 5, "link": LINK,
            "sensors": SENSORS}
    out = str(tmp_path)
    summary, series = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    estimates = []

    class Estimates(Observer):
        def on(self, suffix, msg, t_ns):
            if suffix == graph.DELAY:
                estimates.append(msg)

    ref_summary, ref = run_inprocess(build(tree), Estimates())
    for name in ("x", "y", "z", "vx", "vy", "lat", "lon", "col", "ped", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name] - ref[name])) <= 1e-9, name
    assert summary["link"] == ref_summary["link"]
    assert summary["services"]["ground"]["rct"]["skill"] == ref_summary["rct"]["skill"]  # g, as in process
    assert ref_summary["link"]["up"]["dropped"] > 0 and np.max(np.abs(ref["cn_x"])) > 0
    records = [json.loads(bytes(r[4])) for r in iter_records(os.path.join(out, "run.mcap"))
               if r[0].endswith("/ground/delay")]
    assert len(records) == len(estimates) == 12  # one a second
    assert [r["offset_s"] for r in records] == [e.offset_s for e in estimates]
    assert abs(records[-1]["offset_s"] - 0.5) < 0.06  # 0.5 s offset, less half the 0.1 s delay asymmetry
