"""Security benchmark: prints figures, asserts nothing.

The same sim-clock circle with RCT over the full mesh (plant, onboard, ground, logger as processes), with
authentication and access control (the default) and without (secure=False), alternated `--repeat` times in one
run; prints each speed factor (lockstep loop and end to end), the medians and the ratio secured / open
(target: the secured mesh at most 10 % slower). On a shared 2-core machine the mesh figures are noisy, so it also
times one hop alone: pose -> command ping-pong between a plant and an onboard session on a unix socket, open
against usrpwd + the generated access control, alternated in rounds.

    .venv/bin/python bench/bench_security.py [--duration 100] [--repeat 3] [--round-trips 3000]
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import zenoh  # noqa: E402

from services import graph  # noqa: E402
from services import messages as m  # noqa: E402
from services.mesh import security  # noqa: E402
from services.mesh.topology import unix_mesh  # noqa: E402
from services.mesh.zconfig import build_config  # noqa: E402
from services.mesh_run import run_mesh  # noqa: E402
from services.options import build  # noqa: E402


def one(duration: float, secure: bool) -> tuple[float, float]:
    tree = {"scenario": "circle", "controller": "rct", "duration": duration, "mode": "mesh"}
    with tempfile.TemporaryDirectory() as out:
        s, _ = run_mesh(build({**tree, "out": out}), out, quiet=True, secure=secure)
    return s["loop_speed_factor"], s["speed_factor"]


def hop_rtt_us(secure: bool, n: int) -> float:
    """Median pose -> command round trip (us) between two sessions in this process (plant listens)."""
    with tempfile.TemporaryDirectory() as out:
        topo = unix_mesh(out, ["onboard", "plant"])
        sec = security.RunSecurity(out, "b", topo, secure)
        sessions = {name: zenoh.open(build_config(topo[name].listen, topo[name].connect, extra=sec.settings(name)))
                    for name in ("onboard", "plant")}
        try:
            pose_key, cmd_key = m.key("b", graph.POSE), m.key("b", graph.CMD)
            onboard, plant = sessions["onboard"], sessions["plant"]
            cmd_pub = onboard.declare_publisher(cmd_key, express=True)
            onboard.declare_subscriber(pose_key, lambda s: cmd_pub.put(b"c"))
            cmds = plant.declare_subscriber(cmd_key, zenoh.handlers.FifoChannel(1024))
            pose_pub = plant.declare_publisher(pose_key, express=True)
            deadline = time.monotonic() + 10
            while not (pose_pub.matching_status.matching and cmd_pub.matching_status.matching):
                if time.monotonic() > deadline:
                    raise RuntimeError("the two sessions never matched")
                time.sleep(0.01)
            rtt = []
            for _ in range(n):
                t = time.perf_counter()
                pose_pub.put(b"p")
                cmds.recv()
                rtt.append(time.perf_counter() - t)
            return statistics.median(rtt) * 1e6
        finally:
            for s in sessions.values():
                s.close()
            topo.cleanup()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=100.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=int, default=3, help="runs per setting, alternated")
    p.add_argument("--round-trips", type=int, default=3000, help="per hop measurement")
    a = p.parse_args()
    hop: dict[bool, list[float]] = {True: [], False: []}
    for i in range(5):
        for secure in ((True, False) if i % 2 == 0 else (False, True)):
            hop[secure].append(hop_rtt_us(secure, a.round_trips))
    h_open, h_sec = statistics.median(hop[False]), statistics.median(hop[True])
    print(f"one hop, pose -> command round trip, median of 5 x {a.round_trips}: open {h_open:.0f} us, "
          f"auth+ACL {h_sec:.0f} us, ratio {h_sec / h_open:.3f}")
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
