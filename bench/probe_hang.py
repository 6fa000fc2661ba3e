"""Issue 17's probe: a 1x RCT circle whose logger (or another service) is SIGSTOPped at ~15 s for 15 s; prints the
aircraft's deadline misses, the max error, the status and the faults.

    PYTHONPATH=. flock /tmp/rotorlink-heavy.lock .venv/bin/python bench/probe_hang.py [--victim logger] [--at 15]
        [--for 15] [--duration 40] [--out DIR]
"""
import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from helpers.hang import fly, stop_for  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--victim", default="logger")
    p.add_argument("--at", type=float, default=15.0)
    p.add_argument("--for", dest="hold", type=float, default=15.0)
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--controller", default="rct")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    out = a.out or tempfile.mkdtemp(prefix="probe-hang-")
    code, err, s, _ = fly(out, ["--controller", a.controller],
                          a.duration, [(a.at, stop_for(out, a.victim, a.hold))])
    if s is None:
        print(f"exit {code}, no summary\n{err[-2000:]}")
        return
    svc = s.get("services", {})
    print(json.dumps({
        "exit": code, "status": s.get("status"),
        "deadline_misses": {n: svc.get(n, {}).get("deadline_misses") for n in ("plant", "onboard", "ground")},
        "error_cm_max": {ax: s.get("error_cm", {}).get(ax, {}).get("max") for ax in "xy"},
        "faults": [f"{f['t']:.2f} {f['source']}: {f['what']}" for f in s.get("faults", [])],
        "logger": {k: svc.get("logger", {}).get(k) for k in ("reason", "short", "lost", "complete")},
        "out": out}, indent=1))


if __name__ == "__main__":
    main()
