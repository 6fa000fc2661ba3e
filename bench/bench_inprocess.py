"""In-process baseline: wall time and speed factor of the 400 s circle (target: <= 5 s wall for PD).

    .venv/bin/python bench/bench_inprocess.py [--repeat N] [--controller pd rct]
"""
import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.inprocess import run  # noqa: E402
from services.options import build  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--controller", nargs="+", default=["pd", "rct"])
    args = p.parse_args()
    for controller in args.controller:
        walls = []
        for _ in range(args.repeat):
            summary, _ = run(build({"scenario": "circle", "controller": controller}))
            walls.append(summary["wall_s"])
        best, med = min(walls), statistics.median(walls)
        print(f"in-process circle 400 s, {controller}: wall best {best:.2f} s, median {med:.2f} s, "
              f"speed factor {400 / med:.0f}x (target for pd: <= 5 s wall)")


if __name__ == "__main__":
    main()
