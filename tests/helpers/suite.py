"""`make test`: the suite in two phases on 2 cores, extra pytest arguments passed to each (docs/testing.md).

1. The tests marked `timing` (they judge time strictly: pacing, a writer's rate, a prompt exit, the aircraft's
   deadlines to 1 in 1000), with nothing else of the suite beside them.
2. The other tests marked `wall` (1x flights, mostly asleep) and, beside them, every other test at the scheduler's
   idle priority (SCHED_IDLE): the CPU-bound tests take only the CPU the 1x flights leave, so that the flights run
   as on an idle machine and their sleep is no longer the suite's wall time.

Exit 0 when every phase passed or had nothing selected (pytest's 5), else the first failing phase's code."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

PYTEST = [sys.executable, "-m", "pytest", "-n", "2"]
NOTHING_SELECTED = 5


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # inherited by the workers and their flights


def _verdict(name: str, code: int, started: float) -> int:
    print(f"== {name}: exit {code}, {time.monotonic() - started:.0f} s", flush=True)
    return 0 if code == NOTHING_SELECTED else code


def main(args: list[str]) -> int:
    # loadgroup: a module-scoped 1x flight read by several tests stays on the worker of its xdist_group mark;
    # loadscope: a module-scoped flight stays on one worker.
    t0 = time.monotonic()
    codes = [_verdict("timing", subprocess.call(PYTEST + ["--dist", "loadgroup", "-m", "timing", *args]), t0)]
    t1 = time.monotonic()
    with tempfile.TemporaryFile("w+") as report:  # held until it ends: the two phases' lines do not interleave
        wall = subprocess.Popen(PYTEST + ["--dist", "loadgroup", "-m", "wall and not timing", *args],
                                stdout=report, stderr=subprocess.STDOUT)
        cpu = subprocess.call(PYTEST + ["--dist", "loadscope", "-m", "not wall and not timing", *args],
                              preexec_fn=_idle)
        codes.append(_verdict("CPU-bound, at idle priority", cpu, t1))
        wall_code = wall.wait()
        report.seek(0)
        sys.stdout.write(report.read())
        codes.append(_verdict("wall (1x)", wall_code, t1))
    print(f"== suite: {time.monotonic() - t0:.0f} s", flush=True)
    return next((c for c in codes if c), 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
