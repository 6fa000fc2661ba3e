"""Cost of one rct-da ground update (a fix in: delay estimator, loop model, path model, network learn and
output, the Ref out) and of the onboard's state estimator per tick (IMU, prediction, GPS fusion every 5th tick).
Timed inside a real in-process run (services.inprocess.run, with an Observer that wraps the two calls). Prints
figures only.

    PYTHONPATH=. .venv/bin/python bench/bench_rct_da.py [seconds of circle]

`--skill` instead flies PD, rct-da without its skill gain (rct_da.skill_scale = false, as before issue 19's fix)
and rct-da side by side, in process on 2 workers, and prints the max error per axis of each (whole run, cm) and
rct-da's g (at the end / its lowest): the vibration circle at 0, 1 and 3 s each way, and the wind-field and
turbulence circles at 0.5, 1 and 3 s each way, seeds 1 and 2.

    PYTHONPATH=. .venv/bin/python bench/bench_rct_da.py --skill [--duration S] [--set KEY=VALUE ...]

(--set: an [rct_da] option for the new rct-da, e.g. --set skill_tau=10.)

`--start` flies PD, rct-da before issue 19's start fixes (skill_start 1, skill_warmup 0, late_path and
own_clock_start off) and rct-da with the defaults, on the worst benchmark cells of each class (the step, the
circle, the figure-eight and the laps, with gusts, the wind field, GPS noise or the lossy link) and on the
vibration circle at 0, 1 and 3 s each way, and prints the max error per axis (whole run, cm) and the ratio of
the worse axis to PD's.

    PYTHONPATH=. .venv/bin/python bench/bench_rct_da.py --start
"""
import os
import sys
import time
import tomllib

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


SKILL_CELLS = ([("vibration", d, 1) for d in (0.0, 1.0, 3.0)]
               + [(w, d, seed) for w in ("wind-field", "turbulence") for d in (0.5, 1.0, 3.0) for seed in (1, 2)])
METHODS = {"pd": {"controller": "pd"}, "rct-da old": {"controller": "rct-da", "rct_da": {"skill_scale": False}},
           "rct-da": {"controller": "rct-da"}}


def fly_cell(job):
    (disturbance, delay, seed), method, duration, sets = job
    configure_torch()
    tree = {"scenario": "circle", "disturbance_model": disturbance, "seed": seed, "link": {"delay": delay},
            **METHODS[method]}
    if method == "rct-da" and sets:
        tree["rct_da"] = sets
    if duration:
        tree["duration"] = duration
    summary, _ = run(build(tree))
    e = summary["error_cm"]
    rct = summary.get("rct", {})
    return e["x"]["max"], e["y"]["max"], rct.get("skill"), rct.get("skill_min")


def skill(duration: float | None, sets: dict):
    from multiprocessing import Pool

    jobs = [(cell, m, duration, sets) for cell in SKILL_CELLS for m in METHODS]
    t0 = time.perf_counter()
    with Pool(2) as pool:
        out = dict(zip([(j[0], j[1]) for j in jobs], pool.map(fly_cell, jobs, chunksize=1)))
    print(f"circle{'' if duration is None else f' ({duration:.0f} s)'}: max error x / y over the whole run (cm); "
          f"g x / y at the end (lowest)")
    print(f"{'disturbance':<12} {'delay':>5} {'seed':>4} | {'pd':>13} | {'rct-da old':>13} | {'rct-da':>13} | g")
    worse = {"rct-da old": 0, "rct-da": 0}
    for cell in SKILL_CELLS:
        cols = []
        for m in METHODS:
            x, y, g, g_min = out[(cell, m)]
            cols.append(f"{x:6.2f} /{y:6.2f}")
            if m != "pd":
                px, py = out[(cell, "pd")][:2]
                worse[m] += x > px or y > py
        g, g_min = out[(cell, "rct-da")][2:]
        print(f"{cell[0]:<12} {cell[1]:5.1f} {cell[2]:4d} | " + " | ".join(cols)
              + f" | {g[0]:.2f} / {g[1]:.2f} ({g_min[0]:.2f} / {g_min[1]:.2f})")
    print(f"cells worse than PD (x or y): rct-da old {worse['rct-da old']}, rct-da {worse['rct-da']} "
          f"of {len(SKILL_CELLS)}; {time.perf_counter() - t0:.0f} s on 2 workers")


LOSSY = {"jitter": 0.2, "loss_model": "gemodel", "ge_p": 2.5, "ge_r": 22.5}  # the benchmark's lossy link
GPS = {"gps_std": 0.02, "gps_latency": 0.1}
LAPS = {"scenario": "circle", "duration": 600.0, "circle": {"period": 100.0}}
START_CELLS = {  # name: (path options, disturbance, delay each way (s), seed, link, sensors)
    "step, wind-field, 3 s": ({"scenario": "step"}, "wind-field", 3.0, 2, {}, {}),
    "step, wind-field, lossy, 2 s": ({"scenario": "step"}, "wind-field", 2.0, 2, LOSSY, {}),
    "step, turbulence, 2 s": ({"scenario": "step"}, "turbulence", 2.0, 1, {}, {}),
    "step, vibration, 3 s": ({"scenario": "step"}, "vibration", 3.0, 2, {}, {}),
    "step, vibration, 5 s": ({"scenario": "step"}, "vibration", 5.0, 2, {}, {}),
    "circle, turbulence, gps, 2 s": ({"scenario": "circle"}, "turbulence", 2.0, 1, {}, GPS),
    "circle, turbulence, 2 s": ({"scenario": "circle"}, "turbulence", 2.0, 1, {}, {}),
    "circle, wind-field, 3 s": ({"scenario": "circle"}, "wind-field", 3.0, 1, {}, {}),
    "circle, wind-field+turbulence, 2 s": ({"scenario": "circle"}, "wind-field+turbulence", 2.0, 1, {}, {}),
    "figure8, wind-field, 2 s": ({"scenario": "figure8"}, "wind-field", 2.0, 1, {}, {}),
    "laps, wind-field, 2 s": (LAPS, "wind-field", 2.0, 2, {}, {}),
    "circle, vibration, lossy, 0 s": ({"scenario": "circle"}, "vibration", 0.0, 1, LOSSY, {}),
    "circle, vibration, 0 s": ({"scenario": "circle"}, "vibration", 0.0, 1, {}, {}),
    "circle, vibration, 1 s": ({"scenario": "circle"}, "vibration", 1.0, 1, {}, {}),
    "circle, vibration, 3 s": ({"scenario": "circle"}, "vibration", 3.0, 1, {}, {}),
}
BEFORE = {"skill_start": 1.0, "skill_warmup": 0.0, "late_path": False, "own_clock_start": False}
START_METHODS = {"pd": {"controller": "pd"}, "rct-da before": {"controller": "rct-da", "rct_da": BEFORE},
                 "rct-da": {"controller": "rct-da"}}


def fly_start(job):
    name, method = job
    path, disturbance, delay, seed, link, sensors = START_CELLS[name]
    configure_torch()
    tree = {**path, "disturbance_model": disturbance, "seed": seed, "link": {**link, "delay": delay},
            "sensors": sensors, **START_METHODS[method]}
    e = run(build(tree))[0]["error_cm"]
    return e["x"]["max"], e["y"]["max"]


def start():
    from multiprocessing import Pool

    jobs = [(cell, m) for cell in START_CELLS for m in START_METHODS]
    t0 = time.perf_counter()
    with Pool(2) as pool:
        out = dict(zip(jobs, pool.map(fly_start, jobs, chunksize=1)))
    print("max error x / y over the whole run (cm); in brackets the worse axis's ratio to PD's")
    print(f"{'cell':<36} | {'pd':>15} | {'rct-da before':>22} | {'rct-da':>22}")
    worse = dict.fromkeys(START_METHODS, 0)
    for cell in START_CELLS:
        px, py = out[(cell, "pd")]
        cols = [f"{px:6.2f} / {py:6.2f}"]
        for m in list(START_METHODS)[1:]:
            x, y = out[(cell, m)]
            worse[m] += x > px or y > py
            cols.append(f"{x:6.2f} / {y:6.2f} ({max(x / px, y / py):4.2f})")
        print(f"{cell:<36} | " + " | ".join(f"{c:>15}" for c in cols))
    print(f"cells worse than PD (x or y): rct-da before {worse['rct-da before']}, rct-da {worse['rct-da']} of "
          f"{len(START_CELLS)}; {time.perf_counter() - t0:.0f} s on 2 workers")


def main():
    if "--start" in sys.argv:
        return start()
    if "--skill" in sys.argv:
        args = sys.argv[1:]
        i = args.index("--duration") if "--duration" in args else None
        sets = {k: tomllib.loads(f"v = {v}")["v"] for a, kv in zip(args, args[1:]) if a == "--set"
                for k, v in [kv.split("=", 1)]}
        return skill(float(args[i + 1]) if i is not None else None, sets)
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
