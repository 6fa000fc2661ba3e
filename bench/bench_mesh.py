"""Mesh benchmark: prints figures, asserts nothing.

1. sim clock: the 400 s circle with RCT over the full mesh (plant, onboard, ground, logger as processes), its
   speed factor (target >= 100x; below 20x is a defect), start-up + shutdown (target <= 1 s) and the ratio mesh
   wall / in-process wall (target <= 3.5, goal 1.5), medians of interleaved runs; per-service CPU seconds and a
   timeline of each service's start-up phases show where the time goes.
2. wall clock: a 20 s step at 1x; from its MCAP log, the control loop's period jitter (pose to pose, target p99
   <= 1 ms) and the pose -> command turnaround (one hop plus the onboard's computation).
3. one-hop latency p50/p99 between two processes over the same Node API (bench/bench_hop.py).

    .venv/bin/python bench/bench_mesh.py [--quick] [--repeat N] [--placement auto|off] [--sim-only]
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.inprocess import run  # noqa: E402
from services.logger.reader import iter_records  # noqa: E402
from services.mesh_run import run_mesh  # noqa: E402
from services.options import build  # noqa: E402


def sim_speed(duration: float | None, repeat: int = 3, placement: str = "auto") -> None:
    """Mesh and in-process runs of the same options, interleaved (the machine's speed drifts): the median of each
    figure, and the median of the paired ratios."""
    tree = {"scenario": "circle", "controller": "rct", "duration": duration}
    runs = []
    for _ in range(repeat):
        inproc, _ = run(build(tree))
        with tempfile.TemporaryDirectory() as out:
            mesh, _ = run_mesh(build({**tree, "mode": "mesh", "out": out, "placement": placement}), out, quiet=True)
        runs.append((inproc["wall_s"], mesh))
    med = lambda values: float(np.median(values))  # noqa: E731
    sim = runs[0][1]["sim_s"]
    wall = med([m["wall_s"] for _, m in runs])
    loop = med([m["loop_wall_s"] for _, m in runs])
    overhead = med([m["wall_s"] - m["loop_wall_s"] for _, m in runs])
    inproc = med([w for w, _ in runs])
    print(f"sim clock, circle {sim:.0f} s, rct, full mesh with logger, placement {placement}; median of {repeat} "
          f"interleaved runs:")
    print(f"  mesh: wall {wall:.2f} s end to end ({sim / wall:.0f}x; target >= 100x, defect below 20x); the lockstep "
          f"run itself (plant's first to last tick) {loop:.2f} s ({sim / loop:.0f}x)")
    print(f"  start-up and shutdown (wall - loop): {overhead:.2f} s (target <= 1 s)")
    print(f"  in-process: wall {inproc:.2f} s ({sim / inproc:.0f}x)")
    print(f"  ratio mesh / in-process (paired): {med([m['wall_s'] / w for w, m in runs]):.2f} end to end "
          f"(target <= 3.5, goal 1.5), {med([m['loop_wall_s'] / w for w, m in runs]):.2f} loop to loop")
    names = sorted(runs[0][1]["services"])
    cpu = {n: med([m["services"][n]["cpu_s"] for _, m in runs]) for n in names
           if runs[0][1]["services"][n].get("cpu_s") is not None}
    print("  CPU seconds per service (imports and start-up included):",
          ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()), f"(sum {sum(cpu.values()):.2f})")
    mesh = sorted(runs, key=lambda r: r[1]["wall_s"])[len(runs) // 2][1]
    print("  timeline of the median run, wall s from the launcher's start (spawned, main = imports done, session, "
          "built = cores made, ready = barrier passed, loop_end, done, exited):")
    for name, marks in mesh["timeline"].items():
        print(f"    {name:8s} " + "  ".join(f"{k} {v:.3f}" for k, v in marks.items()))


def wall_jitter(duration: float) -> None:
    with tempfile.TemporaryDirectory() as out:
        opts = build({"scenario": "step", "clock": "wall", "duration": duration, "mode": "mesh", "out": out})
        run_mesh(opts, out, quiet=True)
        poses, cmds = {}, {}
        for topic, log_ns, _, seq, _ in iter_records(os.path.join(out, "run.mcap")):
            if topic.endswith("/heli/pose"):
                poses[seq] = log_ns
            elif topic.endswith("/heli/cmd"):
                cmds[seq] = log_ns
    t = np.array([poses[k] for k in sorted(poses)], dtype=float) * 1e-9
    jitter_ms = np.abs(np.diff(t) - opts.dt) * 1e3
    turn_ms = np.array([cmds[k] - poses[k] for k in cmds if k in poses], dtype=float) * 1e-6
    print(f"wall clock, step {duration:.0f} s at 1x, 50 Hz loop: period jitter p50 {np.percentile(jitter_ms, 50):.3f} ms,"
          f" p99 {np.percentile(jitter_ms, 99):.3f} ms, max {jitter_ms.max():.3f} ms (target p99 <= 1 ms)")
    print(f"  pose -> command turnaround (one hop + onboard computation): p50 {np.percentile(turn_ms, 50):.3f} ms, "
          f"p99 {np.percentile(turn_ms, 99):.3f} ms")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true", help="100 s circle, 10 s wall run")
    p.add_argument("--repeat", type=int, default=3, help="interleaved mesh and in-process runs (medians)")
    p.add_argument("--placement", choices=("auto", "off"), default="auto",
                   help="the mesh's process-to-core placement (off: the OS places the services)")
    p.add_argument("--sim-only", action="store_true", help="only the sim-clock figures")
    args = p.parse_args()
    sim_speed(100.0 if args.quick else None, args.repeat, args.placement)
    if args.sim_only:
        return
    wall_jitter(10.0 if args.quick else 20.0)
    hop = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_hop.py")
    subprocess.run([sys.executable, hop, "-n", "2000"], check=False)


if __name__ == "__main__":
    main()
