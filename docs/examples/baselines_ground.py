"""The figures of docs/baselines-ground.md: the ground baselines against PD and rct-da over the delay, and what
the ground's precise track (sensors.ground_track = "rtk") buys. In process, sim clock, seed 0 unless stated.

    PYTHONPATH=. .venv/bin/python docs/examples/baselines_ground.py [delays|track|all]
"""
import sys

from services.inprocess import run
from services.options import build

DELAYS = (0.0, 1.0, 2.0, 3.0, 5.0)
METHODS = (("pd", "PD (LQR + P)", {}), ("pi", "PD + pi", {}), ("pi-smith", "PD + pi-smith", {}),
           ("pi-smith", "PD + pi-smith, ki = 0 (the preview alone)", {"pi_smith": {"ki": 0.0}}),
           ("rct-da", "PD + rct-da", {}))
SENSORS = {"gps_std": 0.02, "gps_latency": 0.1}


def cell(tree) -> str:
    e = run(build(tree))[0]["error_cm"]
    return f"{e['x']['max']:.1f} / {e['y']['max']:.1f}"


def delays() -> None:
    for scenario in ("circle", "step"):
        print(f"\n{scenario}, max error x / y (cm) against the one-way delay:\n")
        print("| controller | " + " | ".join(f"{d:g} s" for d in DELAYS) + " |")
        print("|---|" + "---:|" * len(DELAYS))
        for controller, label, extra in METHODS:
            row = [cell({"scenario": scenario, "controller": controller, "link": {"delay": d}, **extra})
                   for d in DELAYS]
            print(f"| {label} | " + " | ".join(row) + " |", flush=True)


def track() -> None:
    print("\ncircle, 1 s each way, GPS 2 cm noise + 0.1 s latency, seed 1; max error x / y (cm):\n")
    print("| controller | ground learns from the GPS | from the RTK track |")
    print("|---|---:|---:|")
    for controller in ("pd", "rct", "rct-da", "pi", "pi-smith"):
        row = [cell({"scenario": "circle", "controller": controller, "seed": 1, "link": {"delay": 1.0},
                     "sensors": {**SENSORS, "ground_track": t}}) for t in ("gps", "rtk")]
        print(f"| {controller} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "all"
    if what in ("delays", "all"):
        delays()
    if what in ("track", "all"):
        track()
