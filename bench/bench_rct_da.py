"""Cost of one rct-da ground update (a fix in: delay estimator, loop model, path model, network learn and
output, the Ref out) and of the onboard's state estimator per tick (IMU, prediction, GPS fusion every 5th tick).
Recorded from a real in-process run, then replayed alone. Prints figures only.

    PYTHONPATH=. .venv/bin/python bench/bench_rct_da.py [seconds of circle]
"""
import os
import sys
import time

import numpy as np

from services import compose
from services.ground.rct import configure_torch
from services.options import build

TARGET_GROUND_US = 300.0
TARGET_ONBOARD_US = 50.0
SENSORS = {"gps_std": 0.02, "gps_vel_std": 0.01, "gps_latency": 0.1, "gps_dropout": 5.0, "att_std": 0.002,
           "rate_std": 0.01}


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 200.0
    configure_torch()
    opts = build({"scenario": "circle", "controller": "rct-da", "duration": seconds, "sensors": SENSORS,
                  "link": {"delay": 1.0, "jitter": 0.1, "loss": 5.0}})
    plant, onboard, ground = compose.make_cores(opts)
    up, down = compose.make_receiver(opts, "up"), compose.make_receiver(opts, "down")
    in_flight = [plant.hold_command()] * opts.actuation_delay
    clock = time.perf_counter_ns
    g_us, o_us = [], []
    sensing = onboard.sensing
    spent = [0]

    def timed(f):  # the estimator's share of the onboard tick: its state and its GPS fusion
        def call(*a):
            t0 = clock()
            out = f(*a)
            spent[0] += clock() - t0
            return out
        return call

    sensing.state, sensing.fix = timed(sensing.state), timed(sensing.fix)
    for k in range(opts.n_ticks):
        pose = plant.pose()
        for msg, t_d in up.due_timed(k):
            ground.on_gps(msg, t_d)
        for msg, t_d in down.due_timed(k):
            onboard.on_ref(msg, k, t_d)
        if k % opts.gps_every == 0:
            t0 = clock()
            ref = ground.tick(k)
            g_us.append((clock() - t0) / 1e3)
            down.arrive(ref, 200)
        spent[0] = 0
        cmd, gps = onboard.tick(k, pose)
        o_us.append(spent[0] / 1e3)
        if gps is not None:
            up.arrive(gps, 200)
        in_flight.append(cmd)
        plant.advance(in_flight.pop(0))
    g, o = np.array(g_us[50:]), np.array(o_us[250:])
    print(f"rct-da over a {seconds:.0f} s circle, 1 s +- 0.1 s, 5 % loss, noisy sensors; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"  ground update (per fix, 10 Hz)   mean {g.mean():7.1f} us   p50 {np.percentile(g, 50):7.1f} us   "
          f"p99 {np.percentile(g, 99):7.1f} us   (target <= {TARGET_GROUND_US:.0f} us)")
    print(f"  onboard estimator (per tick)     mean {o.mean():7.1f} us   p50 {np.percentile(o, 50):7.1f} us   "
          f"p99 {np.percentile(o, 99):7.1f} us   (target <= {TARGET_ONBOARD_US:.0f} us)")


if __name__ == "__main__":
    main()
