"""Wall-clock benchmark: prints figures, asserts nothing.

The RCT circle at 1x with the logger on, on an idle machine and with one core kept busy by a spinning process:
deadline misses per 1000 ticks (per service, from summary.json) and the 50 Hz loop's period jitter p50 / p99
(pose to pose, from the MCAP log); the CPU seconds per flight second of each service (the paced plant sleeps
on a timerfd, services/clock.py) and the aircraft's scheduling priority.

    .venv/bin/python bench/bench_wall.py [--duration 20]
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services.logger.reader import iter_records  # noqa: E402
from services.mesh_run import run_mesh  # noqa: E402
from services.options import build  # noqa: E402


def one(duration: float, busy: bool) -> None:
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        with tempfile.TemporaryDirectory() as out:
            opts = build({"scenario": "circle", "controller": "rct", "clock": "wall", "duration": duration,
                          "mode": "mesh", "out": out})
            summary, _ = run_mesh(opts, out, quiet=True)
            poses = {seq: log_ns for topic, log_ns, _, seq, _ in iter_records(os.path.join(out, "run.mcap"))
                     if topic.endswith("/heli/pose")}
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()
    t = np.array([poses[k] for k in sorted(poses)], dtype=float) * 1e-9
    jitter_ms = np.abs(np.diff(t) - opts.dt) * 1e3
    ticks = opts.n_ticks
    misses = {s: summary["services"][s].get("deadline_misses", 0) for s in ("plant", "onboard", "ground")}
    per_k = ", ".join(f"{s} {1000 * n / ticks:.1f}" for s, n in misses.items())
    e = summary["error_cm"]
    services = summary["services"]
    cpu = ", ".join(f"{s} {services[s]['cpu_s'] / duration:.3f}" for s in ("plant", "onboard", "ground", "logger"))
    print(f"{'one busy core' if busy else 'idle machine '}: deadline misses per 1000 ticks: {per_k}; "
          f"period jitter p50 {np.percentile(jitter_ms, 50):.3f} ms, p99 {np.percentile(jitter_ms, 99):.3f} ms, "
          f"max {jitter_ms.max():.2f} ms; max error {e['x']['max']:.2f} / {e['y']['max']:.2f} cm")
    print(f"    CPU s per flight s: {cpu}; aircraft priority {services['plant'].get('priority')}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--duration", type=float, default=20.0)
    args = p.parse_args()
    print(f"wall clock, RCT circle {args.duration:.0f} s at 1x, logger on, 50 Hz")
    one(args.duration, busy=False)
    one(args.duration, busy=True)


if __name__ == "__main__":
    main()
