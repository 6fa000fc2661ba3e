"""Sweep engine: 12 runs of the 400 s circle (6 PD, 6 RCT), serial in this process against dask on 2 workers.

Prints the parallel speed-up (serial / 2 workers; target >= 1.5x) and the engine's per-run overhead (1 worker
against serial, as a share of the mean run; target <= 3 %), with and without the cluster's start-up.
Run: /work/main/.venv/bin/python bench/bench_sweep.py
"""
from __future__ import annotations

import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.clock import wall_seconds  # noqa: E402
from services.sweep import parse_spec, points, run_point  # noqa: E402
from services.sweep.__main__ import execute  # noqa: E402

SPEC = {"scenario": "circle", "seeds": [0, 1, 2, 3, 4, 5], "base": {"duration": 400.0},
        "grid": {"controller": ["pd", "rct"]}}


def engine(pts, workers: int, out: str) -> tuple[float, dict, list]:
    """(wall from the call to the cluster closed, the engine's stamps, rows)."""
    from services.clock import wall_seconds

    rows, stamps = [], {}
    t0 = wall_seconds()
    execute(pts, out, None, workers, lambda p, r: rows.append(r), quiet=True, stamps=stamps)
    return wall_seconds() - t0, {k: v - t0 for k, v in stamps.items()}, rows


def main() -> None:
    pts = points(parse_spec(SPEC))
    assert len(pts) == 12
    run_point({**pts[1].tree, "duration": 1.0})  # imports (torch, control) before the serial clock starts
    t0 = wall_seconds()
    serial_rows = [run_point(p.tree) for p in pts]
    serial = wall_seconds() - t0
    assert all(r["status"] == "ok" for r in serial_rows)
    mean_run = serial / len(pts)
    with tempfile.TemporaryDirectory() as out:
        one, st1, rows1 = engine(pts, 1, out)
        two, st2, rows2 = engine(pts, 2, out)
    assert all(r["status"] == "ok" for r in rows1 + rows2)
    print(f"12 runs of the 400 s circle (6 PD, 6 RCT), in process; machine: {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"  serial, this process:   {serial:6.1f} s  ({mean_run:.2f} s per run)")
    for name, total, st in (("1 worker ", one, st1), ("2 workers", two, st2)):
        print(f"  dask, {name}:        {total:6.1f} s  (cluster up after {st['ready']:.1f} s, last row at "
              f"{st['last_row']:.1f} s, closed {st['closed'] - st['last_row']:.1f} s later)")
    print(f"  speed-up, 2 workers / serial, end to end: {serial / two:5.2f}x; cluster up to last row: "
          f"{serial / (st2['last_row'] - st2['ready']):5.2f}x   (target >= 1.5x)")
    over = (one - serial) / len(pts)
    print(f"  engine overhead per run, 1 worker against serial, end to end (start-up, worker imports, close): "
          f"{over * 1000:5.0f} ms = {100 * over / mean_run:5.1f} % of a run")
    steady = (st1["last_row"] - st1["ready"] - serial) / len(pts)
    print(f"  engine overhead per run, cluster up to last row against serial: {steady * 1000:5.0f} ms = "
          f"{100 * steady / mean_run:5.1f} % of a run   (target <= 3 %)")


if __name__ == "__main__":
    main()
