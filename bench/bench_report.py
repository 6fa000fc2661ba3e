"""Time of the MCAP report for a 400 s circle run (20 000 poses, ~150 000 messages), made without the mesh.
Prints the time of each phase and of the whole `report` call; no asserts. Imports are timed apart: importing
services.options pulls torch and python-control (the RCT and controller config modules), which dominates a
cold CLI start."""
from __future__ import annotations

import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from services.clock import wall_seconds  # noqa: E402

t0 = wall_seconds()
from services.analysis.__main__ import report  # noqa: E402
from services.analysis.figures import report_figures  # noqa: E402,F401  (matplotlib import, timed here)
from services.analysis.load import load  # noqa: E402
from services.analysis.metrics import metrics  # noqa: E402
from services.analysis.synth import record_run  # noqa: E402
from services.options import build  # noqa: E402

IMPORT_S = wall_seconds() - t0


def main() -> None:
    opts = build({"scenario": "circle", "link": {"delay": 0.5, "jitter": 0.05, "loss": 2.0}})
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "run.mcap")
        t = wall_seconds()
        record_run(opts, path)
        print(f"synthetic 400 s run recorded in {wall_seconds() - t:.2f} s ({os.path.getsize(path) / 1e6:.1f} MB)")
        t = wall_seconds()
        run = load(path)
        t_load = wall_seconds() - t
        t = wall_seconds()
        metrics(run)
        t_metrics = wall_seconds() - t
        t = wall_seconds()
        report(path, os.path.join(tmp, "report"))
        t_report = wall_seconds() - t
    print(f"imports {IMPORT_S:.2f} s (once per process)")
    print(f"load {t_load:.3f} s, metrics {t_metrics:.3f} s")
    print(f"report (load + metrics + metrics.json + 4 PNG figures): {t_report:.2f} s")


if __name__ == "__main__":
    main()
