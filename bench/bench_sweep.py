"""Sweep engine: 12 runs of the 400 s circle (6 PD, 6 RCT), serial in this process against dask on 1 and 2 workers.

Prints the parallel speed-up (serial / 2 workers; target >= 1.5x) and the engine's per-run overhead (1 worker
against serial, as a share of the mean run; target <= 3 %). Both are given on warm workers (each has flown one
short run, so torch and python-control are imported, as the serial process has) and end to end (cluster start-up,
worker imports and close included). The overhead is given in wall time and in CPU time (this process, which holds
the LocalCluster's scheduler, plus the workers); CPU time is the steadier figure on a machine shared with others.
Run: /work/main/.venv/bin/python bench/bench_sweep.py
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.clock import wall_seconds  # noqa: E402
from services.sweep import parse_spec, points, run_point  # noqa: E402
from services.sweep.__main__ import connect, execute  # noqa: E402

SPEC = {"scenario": "circle", "seeds": [0, 1, 2, 3, 4, 5], "base": {"duration": 400.0},
        "grid": {"controller": ["pd", "rct"]}}


def engine(pts, workers: int, out: str, warm_tree: dict) -> dict:
    t = {"start": wall_seconds()}
    rows = []
    with connect(None, workers) as client:
        t["up"] = wall_seconds()
        client.run(run_point, warm_tree)  # every worker imports what a run needs
        t["warm"] = wall_seconds()
        cpu0 = sum(client.run(time.process_time).values()) + time.process_time()
        execute(client, pts, out, lambda p, r: rows.append(r), quiet=True)
        t["done"] = wall_seconds()
        t["cpu"] = sum(client.run(time.process_time).values()) + time.process_time() - cpu0
    t["closed"] = wall_seconds()
    assert len(rows) == len(pts) and all(r["status"] == "ok" for r in rows), rows
    return t


def main() -> None:
    pts = points(parse_spec(SPEC))
    assert len(pts) == 12
    warm = {**pts[-1].tree, "duration": 1.0}  # an RCT run: torch too
    run_point(warm)  # imports (torch, control) before the serial clock starts
    t0, c0 = wall_seconds(), time.process_time()
    serial_rows = [run_point(p.tree) for p in pts]
    serial, serial_cpu = wall_seconds() - t0, time.process_time() - c0
    assert all(r["status"] == "ok" for r in serial_rows)
    n = len(pts)
    with tempfile.TemporaryDirectory() as out:
        one = engine(pts, 1, out, warm)
        two = engine(pts, 2, out, warm)
    print(f"12 runs of the 400 s circle (6 PD, 6 RCT), in process; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} (others share this machine)")
    print(f"  serial, this process: {serial:6.1f} s wall, {serial_cpu:6.1f} s CPU ({serial / n:.2f} s per run)")
    for name, t in (("1 worker ", one), ("2 workers", two)):
        print(f"  dask, {name}: {t['done'] - t['warm']:6.1f} s wall, {t['cpu']:6.1f} s CPU on warm workers; "
              f"end to end {t['closed'] - t['start']:.1f} s (start-up {t['up'] - t['start']:.1f} s, "
              f"warm-up {t['warm'] - t['up']:.1f} s, close {t['closed'] - t['done']:.1f} s)")
    print(f"  speed-up, 2 workers over serial: {serial / (two['done'] - two['warm']):.2f}x on warm workers, "
          f"{serial / (two['closed'] - two['start']):.2f}x end to end   (target >= 1.5x)")
    wall = (one["done"] - one["warm"] - serial) / n
    cpu = (one["cpu"] - serial_cpu) / n
    end = (one["closed"] - one["start"] - serial) / n
    print(f"  engine overhead per run, 1 worker against serial: {100 * wall / (serial / n):+.1f} % wall, "
          f"{100 * cpu / (serial_cpu / n):+.1f} % CPU on warm workers ({1000 * cpu:.0f} ms CPU); "
          f"{100 * end / (serial / n):+.1f} % wall end to end   (target <= 3 %)")


if __name__ == "__main__":
    main()
