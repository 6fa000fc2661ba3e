"""Mesh benchmark: prints figures, asserts nothing.

1. sim clock: the 400 s circle with RCT over the full mesh (plant, onboard, ground, logger as processes), its
   speed factor (target >= 100x; below 20x is a defect) and the ratio mesh wall / in-process wall (target <= 1.5);
   per-service CPU seconds show where the time goes.
2. wall clock: a 20 s step at 1x; from its MCAP log, the control loop's period jitter (pose to pose, target p99
   <= 1 ms) and the pose -> command turnaround (one hop plus the onboard's computation).
3. one-hop latency p50/p99 between two processes over the same Node API (bench/bench_hop.py).

    .venv/bin/python bench/bench_mesh.py [--quick]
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


def sim_speed(duration: float | None) -> None:
    tree = {"scenario": "circle", "controller": "rct", "duration": duration}
    inproc, _ = run(build(tree))
    with tempfile.TemporaryDirectory() as out:
        mesh, _ = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True)
    sim = mesh["sim_s"]
    loop = mesh["loop_wall_s"]
    print(f"sim clock, circle {sim:.0f} s, rct, full mesh with logger: wall {mesh['wall_s']:.2f} s end to end, "
          f"speed factor {sim / mesh['wall_s']:.0f}x (target >= 100x, defect below 20x)")
    print(f"  of which the lockstep run itself (plant's first to last tick): {loop:.2f} s, {sim / loop:.0f}x; "
          f"start-up and shutdown {mesh['wall_s'] - loop:.2f} s")
    print(f"  in-process (loop only): wall {inproc['wall_s']:.2f} s ({sim / inproc['wall_s']:.0f}x); "
          f"ratio mesh / in-process = {mesh['wall_s'] / inproc['wall_s']:.1f} end to end, "
          f"{loop / inproc['wall_s']:.1f} loop to loop (target <= 1.5)")
    cpu = {name: rep.get("cpu_s") for name, rep in mesh["services"].items()}
    print("  CPU seconds per service (imports and start-up included):",
          ", ".join(f"{k} {v}" for k, v in sorted(cpu.items()) if v is not None))
    print("  timeline, wall s from the launcher's start (spawned, main = imports done, session, built = cores made,"
          " ready = barrier passed, loop_end, done, exited):")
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
    args = p.parse_args()
    sim_speed(100.0 if args.quick else None)
    wall_jitter(10.0 if args.quick else 20.0)
    hop = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_hop.py")
    subprocess.run([sys.executable, hop, "-n", "2000"], check=False)


if __name__ == "__main__":
    main()
