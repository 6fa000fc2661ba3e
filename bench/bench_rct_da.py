"""Cost of one rct-da ground update (a fix in: delay estimator, loop model, path model, network learn and
output, the Ref out) and of the onboard's state estimator per tick (IMU, prediction, GPS fusion every 5th tick).
Timed inside a real in-process run (services.inprocess.run, with an Observer that wraps the two calls). Prints
figures only.

    PYTHONPATH=. .venv/bin/python bench/bench_rct_da.py [seconds of circle]
"""
import os
import sys
import time

import numpy as np

from services import graph
from services.ground.rct import configure_torch
from services.inprocess import Observer, run
from services.options import build

TARGET_GROUND_US = 300.0
TARGET_ONBOARD_US = 50.0
SENSORS = {"gps_std": 0.02, "gps_vel_std": 0.01, "gps_latency": 0.1, "gps_dropout": 5.0, "att_std": 0.002,
           "rate_std": 0.01}


class Timing(Observer):
    """Times the ground core's update per fix and the onboard estimator's share of each onboard step, in the
    in-process executor's own run (services/inprocess.py)."""

    def start(self, nodes):
        clock = time.perf_counter_ns
        self.g_us, self.o_us, spent = [], [], [0]
        ground, sensing = nodes["ground"].core, nodes["onboard"].core.sensing

        def timed(f, out):
            def call(*a):
                t0 = clock()
                result = f(*a)
                out(clock() - t0)
                return result
            return call

        def add(ns):
            spent[0] += ns

        ground.tick = timed(ground.tick, lambda ns: self.g_us.append(ns / 1e3))
        sensing.state, sensing.fix = timed(sensing.state, add), timed(sensing.fix, add)
        self.spent = spent

    def on(self, suffix, msg, t_ns):
        if suffix == graph.CMD:  # the onboard's step is over: its estimator's share of it
            self.o_us.append(self.spent[0] / 1e3)
            self.spent[0] = 0


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 200.0
    configure_torch()
    opts = build({"scenario": "circle", "controller": "rct-da", "duration": seconds, "sensors": SENSORS,
                  "link": {"delay": 1.0, "jitter": 0.1, "loss": 5.0}})
    timing = Timing()
    run(opts, timing)
    g, o = np.array(timing.g_us[50:]), np.array(timing.o_us[250:])
    print(f"rct-da over a {seconds:.0f} s circle, 1 s +- 0.1 s, 5 % loss, noisy sensors; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"  ground update (per fix, 10 Hz)   mean {g.mean():7.1f} us   p50 {np.percentile(g, 50):7.1f} us   "
          f"p99 {np.percentile(g, 99):7.1f} us   (target <= {TARGET_GROUND_US:.0f} us)")
    print(f"  onboard estimator (per tick)     mean {o.mean():7.1f} us   p50 {np.percentile(o, 50):7.1f} us   "
          f"p99 {np.percentile(o, 99):7.1f} us   (target <= {TARGET_ONBOARD_US:.0f} us)")


if __name__ == "__main__":
    main()
