"""Security benchmark: prints figures, asserts nothing.

The same sim-clock circle with RCT over the full mesh (plant, onboard, ground, logger as processes), with
authentication and access control (the default) and without (secure=False), alternated `--repeat` times in one
run; prints each speed factor (lockstep loop and end to end), the medians and the ratio secured / open
(target: the secured mesh at most 10 % slower).

    .venv/bin/python bench/bench_security.py [--duration 100] [--repeat 3]
"""
import argparse
import os
import statistics
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.mesh_run import run_mesh  # noqa: E402
from services.options import build  # noqa: E402


def one(duration: float, secure: bool) -> tuple[float, float]:
    tree = {"scenario": "circle", "controller": "rct", "duration": duration, "mode": "mesh"}
    with tempfile.TemporaryDirectory() as out:
        s, _ = run_mesh(build({**tree, "out": out}), out, quiet=True, secure=secure)
    return s["loop_speed_factor"], s["speed_factor"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=100.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=int, default=3, help="runs per setting, alternated")
    a = p.parse_args()
    res: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    for i in range(a.repeat):
        for secure in ((True, False) if i % 2 == 0 else (False, True)):
            loop, e2e = one(a.duration, secure)
            res[secure].append((loop, e2e))
            print(f"  run {i + 1} {'auth+ACL' if secure else 'open    '}: loop {loop:6.0f}x   end to end {e2e:5.0f}x")
    med = {k: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v)) for k, v in res.items()}
    print(f"circle {a.duration:.0f} s, rct, full mesh, median of {a.repeat}: "
          f"open loop {med[False][0]:.0f}x / end to end {med[False][1]:.0f}x, "
          f"auth+ACL loop {med[True][0]:.0f}x / end to end {med[True][1]:.0f}x")
    print(f"ratio secured / open speed factor: loop {med[True][0] / med[False][0]:.3f}, "
          f"end to end {med[True][1] / med[False][1]:.3f} (target >= 0.90)")


if __name__ == "__main__":
    main()
