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


def paired(pts, warm_tree: dict) -> list[tuple[float, float, float, float]]:
    """Each point flown here and then on one warm worker, back to back (the pair sees the same load):
    (wall here, wall through the engine, CPU here, CPU on the worker) per point."""
    out = []
    with connect(None, 1) as client:
        client.run(run_point, warm_tree)
        for p in pts:
            t0, c0 = wall_seconds(), time.process_time()
            run_point(p.tree)
            here, here_cpu = wall_seconds() - t0, time.process_time() - c0
            (w0,) = client.run(time.process_time).values()
            t0 = wall_seconds()
            r = client.submit(run_point, p.tree, pure=False).result()
            there = wall_seconds() - t0
            (w1,) = client.run(time.process_time).values()
            assert r["status"] == "ok", r
            out.append((here, there, here_cpu, w1 - w0))
    return out


def main() -> None:
    pts = points(parse_spec(SPEC))
    assert len(pts) == 12
    warm = {**pts[-1].tree, "duration": 1.0}  # an RCT run: torch too
    run_point(warm)  # imports (torch, control) before the serial clock starts
    n = len(pts)
    pairs = paired(pts, warm)
    t0, c0 = wall_seconds(), time.process_time()
    serial_rows = [run_point(p.tree) for p in pts]
    serial, serial_cpu = wall_seconds() - t0, time.process_time() - c0
    assert all(r["status"] == "ok" for r in serial_rows)
    with tempfile.TemporaryDirectory() as out:
        two = engine(pts, 2, out, warm)
    print(f"12 runs of the 400 s circle (6 PD, 6 RCT), in process; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} (others share this machine)")
    print(f"  serial, this process: {serial:6.1f} s wall, {serial_cpu:6.1f} s CPU ({serial / n:.2f} s per run)")
    print(f"  dask, 2 workers: {two['done'] - two['warm']:6.1f} s wall on warm workers; end to end "
          f"{two['closed'] - two['start']:.1f} s (start-up {two['up'] - two['start']:.1f} s, warm-up "
          f"{two['warm'] - two['up']:.1f} s, close {two['closed'] - two['done']:.1f} s)")
    print(f"  speed-up, 2 workers over serial: {serial / (two['done'] - two['warm']):.2f}x on warm workers, "
          f"{serial / (two['closed'] - two['start']):.2f}x end to end   (target >= 1.5x)")
    wall = sorted((b - a) / a for a, b, _, _ in pairs)
    cpu = sorted((d - c) / c for _, _, c, d in pairs)
    ms = sorted(1000 * (b - a) for a, b, _, _ in pairs)
    print(f"  engine overhead per run (one warm worker, each run submitted and awaited, paired with the same run "
          f"here): median {100 * wall[n // 2]:+.1f} % wall ({ms[n // 2]:+.0f} ms; range {100 * wall[0]:+.1f} to "
          f"{100 * wall[-1]:+.1f} %), median {100 * cpu[n // 2]:+.1f} % CPU   (target <= 3 %)")
    start_cost = (two["up"] - two["start"]) + (two["warm"] - two["up"]) + (two["closed"] - two["done"])
    print(f"  once per sweep: start-up, worker imports and close {start_cost:.1f} s "
          f"(= {100 * start_cost / serial:.0f} % of these 12 runs flown serially)")


if __name__ == "__main__":
    main()
