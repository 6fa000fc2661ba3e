"""Mesh benchmark: prints figures, asserts nothing.

1. sim clock: the 400 s circle with RCT over the full secured mesh with the logger, once per grouping of the
   services into processes (`--processes`: the aircraft composed, and one process per service), beside the
   in-process loop and bench_hop's bare round trip between two processes, interleaved: speed, start-up +
   shutdown, the ratio mesh / in-process (composed: target <= 2.0, goal 1.2) and the mesh's cost per tick beyond
   the in-process loop against the round trip (uncomposed: target <= 1.5x); per-process CPU seconds and a
   timeline of each service's start-up phases show where the time goes.
2. wall clock: a 20 s step at 1x; from its MCAP log, the control loop's period jitter (pose to pose, target p99
   <= 1 ms) and the pose -> command turnaround (one hop plus the onboard's computation).
3. one-hop latency p50/p99 between two processes over the same Node API (bench/bench_hop.py).

    .venv/bin/python bench/bench_mesh.py [--quick] [--repeat N] [--placement auto|off] [--sim-only]
        [--processes 'aircraft;separate']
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


def hop_rtt_us(n: int = 2000) -> float:
    """The bare zenoh round trip between two processes (bench_hop's floor: blocking reads, low-latency transport),
    mean us, after a tenth as warm-up."""
    import bench_hop

    warm = n // 10
    return float(np.mean(bench_hop.measure("blocking", True, n + warm)[warm:])) / 1e3


def sim_speed(duration: float | None, repeat: int = 3, placement: str = "auto",
              modes: tuple[str, ...] = ("aircraft", "separate")) -> None:
    """Mesh runs (one per `processes` mode) and in-process runs of the same options, and bench_hop's round trip,
    interleaved (the machine's speed drifts): the median of each figure, and the median of the paired ratios."""
    tree = {"scenario": "circle", "controller": "rct", "duration": duration}
    rounds = []
    for _ in range(repeat):
        inproc, _ = run(build(tree))
        got = {"inproc": inproc["wall_s"], "hop": hop_rtt_us()}
        for mode in modes:  # "GROUPING" or "GROUPING/KERNELS" (e.g. flight/compiled)
            grouping, _, kernels = mode.partition("/")
            with tempfile.TemporaryDirectory() as out:
                got[mode], _ = run_mesh(build({**tree, "mode": "mesh", "out": out, "placement": placement,
                                               "processes": grouping, "kernels": kernels or "auto"}), out,
                                        quiet=True)
        rounds.append(got)
    med = lambda values: float(np.median(values))  # noqa: E731
    first = rounds[0][modes[0]]
    sim, ticks = first["sim_s"], round(first["sim_s"] / 0.02)
    inproc, hop = med([r["inproc"] for r in rounds]), med([r["hop"] for r in rounds])
    print(f"sim clock, circle {sim:.0f} s, rct, full secured mesh with logger, placement {placement}; median of "
          f"{repeat} interleaved rounds:")
    print(f"  in-process: wall {inproc:.2f} s ({sim / inproc:.0f}x); bare zenoh round trip between two processes "
          f"(bench_hop, blocking, low latency): {hop:.1f} us")
    for mode in modes:
        ms = [r[mode] for r in rounds]
        wall, loop = med([m["wall_s"] for m in ms]), med([m["loop_wall_s"] for m in ms])
        beyond = med([(r[mode]["loop_wall_s"] - r["inproc"]) / ticks * 1e6 for r in rounds])
        print(f"  processes = {mode} {ms[0]['processes']}:")
        print(f"    wall {wall:.2f} s end to end ({sim / wall:.0f}x); the lockstep run itself {loop:.2f} s "
              f"({sim / loop:.0f}x); start-up and shutdown {med([m['wall_s'] - m['loop_wall_s'] for m in ms]):.2f} s")
        print(f"    mesh / in-process (paired): {med([r[mode]['loop_wall_s'] / r['inproc'] for r in rounds]):.2f} "
              f"loop to loop, {med([r[mode]['wall_s'] / r['inproc'] for r in rounds]):.2f} end to end "
              f"(composed: target <= 2.0, goal 1.2)")
        print(f"    cost per tick beyond the in-process loop: {beyond:.1f} us = "
              f"{med([(r[mode]['loop_wall_s'] - r['inproc']) / ticks * 1e6 / r['hop'] for r in rounds]):.2f} x "
              f"the round trip (uncomposed: target <= 1.5)")
        cpu = {}  # a composed process's services each report the process's CPU: counted once
        for proc, members in ms[0]["processes"].items():
            values = [m["services"][members[0]].get("cpu_s") for m in ms]
            if all(v is not None for v in values):
                cpu[proc] = med(values)
        print("    CPU seconds per process (imports and start-up included):",
              ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()), f"(sum {sum(cpu.values()):.2f})")
        mesh = sorted(ms, key=lambda m: m["wall_s"])[len(ms) // 2]
        print("    timeline of the median run, wall s from the launcher's start (spawned, main = imports done, "
              "session, built = cores made, ready = barrier passed, loop_end, done, exited):")
        for name, marks in mesh["timeline"].items():
            print(f"      {name:8s} " + "  ".join(f"{k} {v:.3f}" for k, v in marks.items()))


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
    p.add_argument("--processes", default="aircraft;separate",
                   help="the mesh's groupings to fly, joined by ';': each a value of the option processes, "
                        "optionally /KERNELS (e.g. flight/compiled)")
    args = p.parse_args()
    sim_speed(100.0 if args.quick else None, args.repeat, args.placement, tuple(args.processes.split(";")))
    if args.sim_only:
        return
    wall_jitter(10.0 if args.quick else 20.0)
    hop = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_hop.py")
    subprocess.run([sys.executable, hop, "-n", "2000"], check=False)


if __name__ == "__main__":
    main()
