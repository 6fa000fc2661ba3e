"""Cost of one RCT `step` (forward + analytic update + forward) on CPU, one thread. Prints figures only.

    .venv/bin/python bench/bench_rct.py [n_calls]
"""
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from services import jit  # noqa: E402
from services.ground.rct import RCT, RCTConfig, configure_torch  # noqa: E402

TARGET_US = 200.0


def bench(cfg: RCTConfig, n: int, what: str = "step") -> np.ndarray:
    net = RCT(cfg, seed=0)
    w, R, dt = 2 * math.pi / 400.0, 0.75, 0.02  # the paper's circle
    args = []
    for k in range(n + 500):
        t = k * dt
        s, c = math.sin(w * t), math.cos(w * t)
        args.append(([R * s, R - R * c], [R * w * c, R * w * s], [-R * w * w * s, R * w * w * c],
                     [0.1 * c, -0.05 * s], [0.01 * s, 0.0]))
    ts = np.empty(n)
    call = net.step if what == "step" else (lambda xd, vd, ad, e, ed: net.predict(xd, vd, ad))
    for a in args[:500]:  # warm-up
        call(*a)
    clock = time.perf_counter_ns
    for i, a in enumerate(args[500:]):
        t0 = clock()
        call(*a)
        ts[i] = clock() - t0
    return ts / 1e3


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20_000
    configure_torch()
    print(f"RCT cost per call over {n} calls, one torch thread, float64 (target <= {TARGET_US:.0f} us per step)")
    print(f"  load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (other load inflates mean and p99)")
    for compiled in (False, True):  # torch, then the numba kernel (services/jit.py), as in process
        jit.enable(compiled)
        for label, cfg, what in (("step decoupled (default)", RCTConfig(), "step"),
                                 ("step coupled", RCTConfig(form="coupled"), "step"),
                                 ("predict only (default)", RCTConfig(), "predict")):
            us = bench(cfg, n, what)
            print(f"  {'compiled' if compiled else 'torch':8s} {label:26s} mean {us.mean():7.1f} us   "
                  f"p50 {np.percentile(us, 50):7.1f} us   p99 {np.percentile(us, 99):7.1f} us")


if __name__ == "__main__":
    main()
