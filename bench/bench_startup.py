"""Start-up benchmark (issue 21 item 4): prints figures, asserts nothing.

Side by side, interleaved rounds of three processes started from here as a user would start them:

1. `python -c "import torch"`: the floor an RCT run cannot go below on this machine;
2. an RCT run on the mesh (`python -m services.launch circle --controller rct`, logger on, secured): the wall
   time from launch to the first tick (the plant past the start-up barrier); target: minus (1), <= 0.3 s;
3. a PD run on the mesh (`python -m services.launch step`, 1 s of flight): launch to exit, and that minus the
   lockstep loop itself (start and stop); target <= 1 s.

Also the CPU seconds of each run, every process included (what a test pays per mesh run), and a split of one PD
run's CPU per process. Medians of the rounds.

4. `--spawn`: instead, a 1 s PD and a 1 s RCT circle on the mesh (sim clock) with the services forked from the
   fork server (`--set spawn=fork`, sim clock's default) and exec'd one by one (`spawn=exec`), interleaved:
   wall and CPU of every process, side by side.

    .venv/bin/python bench/bench_startup.py [--repeat N] [--root DIR ...] [--processes GROUPING ...] [--spawn]

With --root (more than once), the same rounds also run the code of each DIR (e.g. an export of the commit
before a change: `git archive main | tar -x -C DIR`), interleaved with this checkout's, for a paired comparison.
One round of each is flown first and not counted (caches, the LQR gain's included).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], root: str = ROOT) -> tuple[float, float, float]:
    """(launch time, wall s, CPU s of the process and everything it waited for); perf_counter is the clock the
    services stamp their phases with (services/clock.py), so the two can be subtracted."""
    c0, t0 = _cpu_children(), time.perf_counter()
    subprocess.run(cmd, cwd=root, env={**os.environ, "PYTHONPATH": root}, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return t0, time.perf_counter() - t0, _cpu_children() - c0


def mesh_run(args: list[str], root: str = ROOT) -> dict:
    with tempfile.TemporaryDirectory() as out:
        t0, wall, cpu = timed([sys.executable, "-m", "services.launch", *args, "--out", out, "--quiet"], root)
        with open(os.path.join(out, "summary.json")) as f:
            s = json.load(f)
    plant = s["services"]["plant"]
    return {"first_tick": plant["phases"]["ready"] - t0, "wall": wall, "loop": s["loop_wall_s"], "cpu": cpu,
            "per_process": per_process(s)}


def per_process(summary: dict) -> dict:
    """CPU s per process: a composed one's services each report the process's, so it is counted once."""
    procs = summary.get("processes") or {n: [n] for n in summary["services"]}
    return {p: summary["services"].get(members[0], {}).get("cpu_s") for p, members in procs.items()}


RCT = ["circle", "--controller", "rct", "--duration", "2"]
PD = ["step", "--duration", "1"]


def report(name: str, torch: list, rct: list, pd: list) -> None:
    med = lambda values: float(np.median(values))  # noqa: E731
    print(f"{name}:")
    first = med([r["first_tick"] for r in rct])
    beyond = med([r["first_tick"] - w for r, (_, w, _) in zip(rct, torch)])
    print(f"  RCT on the mesh: launch to first tick {first:.2f} s; beyond the torch import (paired) {beyond:.2f} s "
          f"(target <= 0.3 s); launch to exit {med([r['wall'] for r in rct]):.2f} s, CPU of every process "
          f"{med([r['cpu'] for r in rct]):.2f} s")
    print(f"  PD on the mesh (1 s flown): launch to exit {med([r['wall'] for r in pd]):.2f} s, of which the loop "
          f"{med([r['loop'] for r in pd]):.2f} s: start and stop {med([r['wall'] - r['loop'] for r in pd]):.2f} s "
          f"(target <= 1 s); launch to first tick {med([r['first_tick'] for r in pd]):.2f} s; CPU of every "
          f"process {med([r['cpu'] for r in pd]):.2f} s")
    split = {n: med([r["per_process"][n] for r in pd]) for n in pd[0]["per_process"]
             if pd[0]["per_process"][n] is not None}
    print("  PD, CPU s per process (its start-up included):", ", ".join(f"{k} {v:.2f}" for k, v in split.items()),
          f"; the launcher and the rest: {med([r['cpu'] for r in pd]) - sum(split.values()):.2f}")


def spawn_modes(repeat: int) -> None:
    """Fork against exec, 1 s of PD and of RCT each, interleaved; medians."""
    runs = {(c, m): [] for c in ("pd", "rct") for m in ("fork", "exec")}
    for i in range(repeat + 1):  # the first round warms the caches and is not counted
        for (controller, mode), got in runs.items():
            r = mesh_run(["circle", "--controller", controller, "--duration", "1", "--set", f"spawn={mode}"])
            if i:
                got.append(r)
    med = lambda values: float(np.median(values))  # noqa: E731
    print(f"1 s circle on the mesh, sim clock, median of {repeat} interleaved rounds (wall s, CPU s of every process):")
    for controller in ("pd", "rct"):
        f, e = runs[(controller, "fork")], runs[(controller, "exec")]
        print(f"  {controller:3s}  fork: wall {med([r['wall'] for r in f]):.2f}, CPU {med([r['cpu'] for r in f]):.2f}, "
              f"first tick {med([r['first_tick'] for r in f]):.2f}   exec: wall {med([r['wall'] for r in e]):.2f}, "
              f"CPU {med([r['cpu'] for r in e]):.2f}, first tick {med([r['first_tick'] for r in e]):.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--root", action="append", default=[], help="also measure the code in this directory")
    ap.add_argument("--spawn", action="store_true", help="fork against exec (4. above) instead")
    ap.add_argument("--processes", action="append", default=[],
                    help="this checkout also with this grouping of the services (--processes, docs/mesh.md)")
    a = ap.parse_args()
    if a.spawn:
        spawn_modes(a.repeat)
        return 0
    # (label, root, extra arguments): this checkout as it is, with each grouping asked for, and each --root
    cases = [("this checkout", ROOT, []), *((f"this checkout, --processes {g}", ROOT, ["--processes", g])
                                            for g in a.processes),
             *((os.path.abspath(r), os.path.abspath(r), []) for r in a.root)]
    for _, root, extra in cases:  # the warm-up round
        mesh_run(RCT + extra, root), mesh_run(PD + extra, root)
    torch = []
    rct, pd = {c[0]: [] for c in cases}, {c[0]: [] for c in cases}
    for _ in range(a.repeat):
        torch.append(timed([sys.executable, "-c", "import torch"]))
        for label, root, extra in cases:
            rct[label].append(mesh_run(RCT + extra, root))
            pd[label].append(mesh_run(PD + extra, root))
    t_torch = float(np.median([w for _, w, _ in torch]))
    print(f"start-up, median of {a.repeat} interleaved rounds (wall s, from the launch of the process):")
    print(f"  python -c 'import torch': {t_torch:.2f} s, CPU {float(np.median([c for _, _, c in torch])):.2f} s")
    for label, _, _ in cases:
        report(label, torch, rct[label], pd[label])
    return 0


if __name__ == "__main__":
    sys.exit(main())
