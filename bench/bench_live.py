"""Live-view benchmark: prints figures, asserts nothing.

1. sim clock: the circle with RCT over the full mesh, without --live, with --live and no client, and with --live
   and one headless client subscribed to every channel; runs alternate (--repeat of each) and the median speed
   factors are compared as ratios (target: with a client <= 10 % slower, i.e. ratio >= 0.90). Both the end-to-end
   speed factor and the lockstep loop's own (loop_speed_factor) are shown: the viewer's start-up before the
   flight counts in the first only.
2. wall clock: a 1x step with one client; the viewer's CPU per second of flight and what it served.

    .venv/bin/python bench/bench_live.py [--quick] [--repeat N]
"""
import argparse
import os
import statistics
import sys
import subprocess
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from services.mesh.topology import free_tcp_ports  # noqa: E402
from services.mesh_run import run_mesh  # noqa: E402
from services.options import build  # noqa: E402

CLIENT = ("import sys; from tests.helpers.fox_client import collect_sync; "
          "print(len(collect_sync(sys.argv[1], 600.0).messages))")


def one_run(tree: dict, mode: str) -> dict:
    """mode: "plain", "live" (no client) or "client" (one subscribed client reading everything)."""
    live = None
    client = None
    if mode != "plain":
        live = f"127.0.0.1:{free_tcp_ports(1)[0]}"
    if mode == "client":  # its own process, as the Foxglove app would be
        client = subprocess.Popen([sys.executable, "-c", CLIENT, f"ws://{live}"], stdout=subprocess.PIPE, text=True,
                                  cwd=ROOT)
    with tempfile.TemporaryDirectory() as out:
        summary, _ = run_mesh(build({**tree, "mode": "mesh", "out": out}), out, quiet=True, live=live)
    if client:
        summary["client_messages"] = int(client.communicate(timeout=30)[0] or 0)
    return summary


def sim(duration: float, repeat: int) -> None:
    tree = {"scenario": "circle", "controller": "rct", "duration": duration}
    runs = {"plain": [], "live": [], "client": []}
    for _ in range(repeat):
        for mode in runs:
            runs[mode].append(one_run(tree, mode))
    sim_s = runs["plain"][0]["sim_s"]

    def med(mode: str, key: str) -> float:
        return statistics.median(r["sim_s"] / r[key] for r in runs[mode])

    print(f"sim clock, circle {sim_s:.0f} s, rct, full mesh with logger, median of {repeat}:")
    for mode, label in (("plain", "without --live"), ("live", "--live, no client"),
                        ("client", "--live, one subscribed client")):
        print(f"  {label:32s} speed factor {med(mode, 'wall_s'):6.1f}x end to end, "
              f"{med(mode, 'loop_wall_s'):6.1f}x lockstep loop")
    for mode in ("live", "client"):
        print(f"  ratio {mode:6s} / plain: end to end {med(mode, 'wall_s') / med('plain', 'wall_s'):.3f}, "
              f"loop {med(mode, 'loop_wall_s') / med('plain', 'loop_wall_s'):.3f} (target >= 0.90)")
    last = runs["client"][-1]
    v = last["services"]["viewer"]
    print(f"  with the client: viewer served {sum(v['served'].values())} messages "
          f"(client got {last['client_messages']}), ring-overwritten {sum(v['overwritten'].values())} "
          f"(sim-clock thinning), viewer CPU {v['cpu_s']:.2f} s")
    v = runs["live"][-1]["services"]["viewer"]
    print(f"  with no client: viewer received {v['received']} messages, CPU {v['cpu_s']:.2f} s")


def wall(duration: float) -> None:
    r = one_run({"scenario": "step", "clock": "wall", "duration": duration}, "client")
    v = r["services"]["viewer"]
    print(f"wall clock, step {duration:.0f} s at 1x with one client: viewer CPU {v['cpu_s']:.2f} s "
          f"({100 * v['cpu_s'] / duration:.1f} % of a core, start-up included), served "
          f"{sum(v['served'].values())} messages, client got {r['client_messages']}, "
          f"overwritten {sum(v['overwritten'].values())}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="shorter runs")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    sim(60.0 if args.quick else 200.0, 1 if args.quick else args.repeat)
    wall(5.0 if args.quick else 20.0)


if __name__ == "__main__":
    main()
