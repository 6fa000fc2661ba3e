"""Sweep engine: 12 runs of the 400 s circle (6 PD, 6 RCT), serial in this process against dask on 1 and 2 workers.

Prints the parallel speed-up (serial / 2 warm workers, best of 3 interleaved repeats, beside a bare process pool
of 2; target >= 1.5x), the once-per-sweep costs (cluster start-up, worker imports, close), and the engine's
per-run overhead (each run flown here and then on one warm worker, back to back; target <= 3 %), in wall and in CPU
time (the worker's). Warm: each worker has flown one short run, so torch and python-control are imported, as this
process has.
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


def _nothing():
    return None


def main(repeats: int = 3) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor


    pts = points(parse_spec(SPEC))
    n = len(pts)
    assert n == 12
    trees = [p.tree for p in pts]
    warm = {**trees[-1], "duration": 1.0}  # an RCT run: torch too
    run_point(warm)  # imports (torch, control) before the serial clock starts
    pairs = paired(pts, warm)
    serial, engine, pool = [], [], []
    t0 = wall_seconds()
    with tempfile.TemporaryDirectory() as out, connect(None, 2) as client, \
            ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
        up = wall_seconds() - t0
        client.run(run_point, warm)
        warm_s = wall_seconds() - t0 - up
        list(ex.map(run_point, [warm] * 4, chunksize=1))
        for _ in range(repeats):  # interleaved; the minimum of each is the least disturbed by others' work
            t = wall_seconds()
            assert all(run_point(tr)["status"] == "ok" for tr in trees)
            serial.append(wall_seconds() - t)
            rows = []
            t = wall_seconds()
            execute(client, pts, out, lambda p, r: rows.append(r), quiet=True)
            engine.append(wall_seconds() - t)
            assert len(rows) == n and all(r["status"] == "ok" for r in rows)
            t = wall_seconds()
            list(ex.map(run_point, trees, chunksize=1))
            pool.append(wall_seconds() - t)
        t = wall_seconds()
        for _ in range(50):  # the engine's own round trip: submit, schedule, run nothing, return
            client.submit(_nothing, pure=False).result()
        trip = (wall_seconds() - t) / 50
        t = wall_seconds()
    close = wall_seconds() - t
    s, e, b = min(serial), min(engine), min(pool)
    print(f"12 runs of the 400 s circle (6 PD, 6 RCT), in process; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} (others share this machine); best of {repeats}, interleaved")
    print(f"  serial, this process:            {s:6.1f} s ({s / n:.2f} s per run; all: "
          f"{', '.join(f'{x:.1f}' for x in serial)})")
    print(f"  dask, 2 warm workers:            {e:6.1f} s (all: {', '.join(f'{x:.1f}' for x in engine)})")
    print(f"  bare ProcessPoolExecutor of 2:   {b:6.1f} s (all: {', '.join(f'{x:.1f}' for x in pool)})")
    print(f"  speed-up, 2 workers over serial: {s / e:.2f}x (target >= 1.5x); a bare pool of 2 processes: "
          f"{s / b:.2f}x")
    print(f"  once per sweep: cluster start-up {up:.1f} s, worker imports {warm_s:.1f} s, close (with the pool) "
          f"{close:.1f} s; end to end these 12 runs would take {up + warm_s + e + close:.1f} s = "
          f"{s / (up + warm_s + e + close):.2f}x")
    print(f"  engine round trip of an empty task, one at a time: {1000 * trip:.1f} ms = {100 * trip / (s / n):.2f} % "
          f"of a run   (target <= 3 %)")
    wall = sorted((b - a) / a for a, b, _, _ in pairs)
    cpu = sorted((d - c) / c for _, _, c, d in pairs)
    ms = sorted(1000 * (b - a) for a, b, _, _ in pairs)
    print(f"  engine overhead per run (one warm worker, each run submitted and awaited, paired with the same run "
          f"here): median {100 * wall[n // 2]:+.1f} % wall ({ms[n // 2]:+.0f} ms; range {100 * wall[0]:+.1f} to "
          f"{100 * wall[-1]:+.1f} %), median {100 * cpu[n // 2]:+.1f} % CPU   (target <= 3 %)")


if __name__ == "__main__":
    main()
