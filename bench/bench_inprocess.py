"""In-process baseline: wall time and speed factor of the 400 s circle (target: <= 5 s wall for PD).

    .venv/bin/python bench/bench_inprocess.py [--repeat N] [--controller pd rct rct-da] [--against CHECKOUT]
                                              [--kernels auto|compiled|python]

With --against (a checkout of the reference code, e.g. a worktree of main), each flight runs in a subprocess of
its own with its own PYTHONPATH, this checkout and the reference alternating, and the ratios of the median loop
walls are printed (the issue 21 figures). A first flight per side warms numba's cache and is not counted.
--kernels sets the options' `kernels` on each side that has that option (a checkout from before issue 21 has not):
`--kernels python` against such a checkout compares the executors alone, both loops in plain Python.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, HERE)

ONE = ("import json, sys; from services.inprocess import run; from services.options import RunOptions, build; "
       "tree = {'scenario': 'circle', 'controller': sys.argv[1]}; "
       "tree.update({'kernels': sys.argv[2]} if sys.argv[2] and 'kernels' in RunOptions.__dataclass_fields__ else {}); "
       "s, _ = run(build(tree)); print(json.dumps(s['wall_s']))")


def flight(checkout: str, controller: str, kernels: str | None = None) -> float:
    env = dict(os.environ, PYTHONPATH=checkout)
    out = subprocess.run([sys.executable, "-c", ONE, controller, kernels or ""], cwd=checkout, env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--controller", nargs="+", default=["pd", "rct"])
    p.add_argument("--against", help="a checkout of the reference code to pair with this one")
    p.add_argument("--kernels", choices=("auto", "compiled", "python"), default=None,
                   help="the options' kernels (default: the options' own default)")
    args = p.parse_args()
    if args.against:
        ref = os.path.abspath(args.against)
        kernels = f" (kernels {args.kernels})" if args.kernels else ""
        for controller in args.controller:
            flight(HERE, controller, args.kernels), flight(ref, controller, args.kernels)  # warm caches
            ours, theirs = [], []
            for _ in range(args.repeat):
                ours.append(flight(HERE, controller, args.kernels))
                theirs.append(flight(ref, controller, args.kernels))
            a, b = statistics.median(ours), statistics.median(theirs)
            print(f"in-process circle 400 s, {controller}{kernels}: this {a:.2f} s, reference {b:.2f} s (medians of "
                  f"{args.repeat}, loop wall): {b / a:.2f}x faster")
        return
    from services.inprocess import run
    from services.options import build

    for controller in args.controller:
        walls = []
        for _ in range(args.repeat):
            tree = {"scenario": "circle", "controller": controller, **({"kernels": args.kernels} if args.kernels else {})}
            summary, _ = run(build(tree))
            walls.append(summary["wall_s"])
        best, med = min(walls), statistics.median(walls)
        print(f"in-process circle 400 s, {controller}: wall best {best:.2f} s, median {med:.2f} s, "
              f"speed factor {400 / med:.0f}x (target for pd: <= 5 s wall)")


if __name__ == "__main__":
    main()
