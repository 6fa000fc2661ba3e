"""In-process baseline: wall time and speed factor of the 400 s circle (target: <= 5 s wall for PD).

    .venv/bin/python bench/bench_inprocess.py [--repeat N] [--controller pd rct rct-da] [--against CHECKOUT]
                                              [--kernels auto|compiled|python] [--cells]

With --against (a checkout of the reference code, e.g. a worktree of main), each flight runs in a subprocess of
its own with its own PYTHONPATH, this checkout and the reference alternating, and the ratios of the median loop
walls are printed (the issue 21 figures). A first flight per side warms numba's cache and is not counted.
--kernels sets the options' `kernels` on each side that has that option (a checkout from before issue 21 has not):
`--kernels python` against such a checkout compares the executors alone, both loops in plain Python.

--cells times what the benchmark's matrix pays per run instead: services.sweep.run_point (build, loop, series,
summary, errors per lap) of one cell, its second call in one process, for each method of --controller (default
the seven below) on the vibration circle and the wind-field laps, at 1 s each way; with --against, both sides.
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


# A benchmark cell's flags (docs/benchmark.md's commands), per method and per path.
METHODS = {"pd": "--controller pd", "rct": "--controller rct", "rct-da": "--controller rct-da",
           "lqi": "--set onboard_controller=\"lqi\" --set onboard.path=\"mission\" --set lqi.q_int=3.0",
           "dob": "--set onboard_controller=\"dob\" --set onboard.path=\"mission\" --set dob.tau=0.25",
           "pi-smith": "--controller pi-smith --set pi_smith.ki=1.0", "ilc": "--controller ilc"}
PATHS = {"circle": "--set disturbance_model=\"vibration\"",
         "laps": "--duration 600.0 --set circle.period=100.0 --set disturbance_model=\"wind-field\""}
CELL = ("import json, shlex, sys; from services.launch import parser, tree_from_args; "
        "from services.sweep import run_point; tree = tree_from_args(parser().parse_args(shlex.split(sys.argv[1]))); "
        "laps = '--duration' in sys.argv[1]; run_point(dict(tree), laps=laps); r = run_point(dict(tree), laps=laps); "
        "print(json.dumps([r['wall_s'], r['error_x_max'], r['status']]))")


def cell(checkout: str, method: str, path: str) -> tuple:
    """(wall s, x max cm, status) of the cell's second run_point in one process."""
    args = f"circle --in-process --seed 1 {METHODS[method]} {PATHS[path]} --set link.delay=1.0"
    env = dict(os.environ, PYTHONPATH=checkout)
    out = subprocess.run([sys.executable, "-c", CELL, args], cwd=checkout, env=env, check=True,
                         capture_output=True, text=True).stdout
    return tuple(json.loads(out.strip().splitlines()[-1]))


def cells(methods, against: str | None) -> None:
    for path in PATHS:
        for method in methods:
            ours = cell(HERE, method, path)
            line = f"warm cell, {path}, {method}: this {ours[0]:.2f} s ({ours[1]:.4f} cm, {ours[2]})"
            if against:
                theirs = cell(against, method, path)
                line += f", reference {theirs[0]:.2f} s ({theirs[1]:.4f} cm): {theirs[0] / ours[0]:.2f}x"
            print(line, flush=True)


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
    p.add_argument("--cells", action="store_true", help="time a warm benchmark cell per method and path")
    args = p.parse_args()
    if args.cells:
        methods = args.controller if "--controller" in sys.argv else list(METHODS)
        cells(methods, os.path.abspath(args.against) if args.against else None)
        return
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
