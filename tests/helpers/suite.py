"""`make test`: the suite in three phases on 2 cores, extra pytest arguments passed to each (docs/testing.md).

1. The tests marked `alone` (a 1x flight that allows 1 deadline miss in 1000 ticks), with nothing beside them.
2. The other tests marked `wall` (1x flights, mostly asleep), two at a time, with nothing beside them. On this
   2-core machine even work at the scheduler's idle priority (SCHED_IDLE) beside them made 1x flights miss their
   deadlines (8 of 16 once, beside a CPU-bound study at idle priority), so the pure tests no longer fill their
   idle CPU.
3. Once the 1x flights are done, every other test (processes, sockets, the timing of a replay or an exit) at the
   usual priority, and beside them the tests marked `pure` (computed in the test process only) at idle priority:
   they take only the CPU the others leave.

Each phase collects only the test files that can hold its tests (`phase_files`: collecting every file costs a
pytest process about 7 CPU-s, most of it imports: torch, scipy, hypothesis), unless ARGS name files themselves.
The phases share one directory for the flights the suite flies once (tests/conftest.py). Exit 0 when every phase
passed or had nothing selected (pytest's 5), else the first failing phase's code."""
from __future__ import annotations

import glob
import os
import re
import subprocess
import sys
import tempfile
import time

PYTEST = [sys.executable, "-m", "pytest", "-n", "2"]
WALL_WORKERS = 2  # three 1x flights at a time on two cores missed deadlines (5 in 300 ticks, the budget 4)
NOTHING_SELECTED = 5
TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODULE_MARK = re.compile(r"^pytestmark = pytest\.mark\.(\w+)\s*(#.*)?$", re.M)


def phase_files(tests: str = TESTS) -> dict[str, list[str]]:
    """The test files each phase collects: a file that mentions `mark.alone`, `mark.wall` or `mark.pure` is
    collected by that phase; every file is collected by the rest unless its whole module is marked pure or wall
    (`pytestmark = pytest.mark.pure`). A superset of each phase's tests: its -m expression still selects them."""
    out: dict[str, list[str]] = {"alone": [], "wall": [], "pure": [], "rest": []}
    for path in sorted(glob.glob(os.path.join(tests, "test_*.py"))):
        with open(path) as f:
            text = f.read()
        for mark in ("alone", "wall", "pure"):
            if f"mark.{mark}" in text:
                out[mark].append(path)
        if not {m.group(1) for m in MODULE_MARK.finditer(text)} & {"pure", "wall"}:
            out["rest"].append(path)
    return out


def _names_files(args: list[str]) -> bool:
    return any(os.path.exists(a.split("::")[0]) for a in args if not a.startswith("-"))


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # inherited by the workers


def _verdict(name: str, code: int, started: float, by: str = "") -> int:
    print(f"== {name}: exit {code}, {by}{time.monotonic() - started:.0f} s", flush=True)
    return 0 if code == NOTHING_SELECTED else code


def main(args: list[str]) -> int:
    # loadgroup: a 1x flight read by several tests stays on the worker of its xdist_group mark; loadscope: a
    # module-scoped flight stays on one worker.
    t0 = time.monotonic()
    files = phase_files() if not _names_files(args) else {name: [] for name in ("alone", "wall", "pure", "rest")}
    with tempfile.TemporaryDirectory(prefix="rotorlink-suite-") as shared, tempfile.TemporaryFile("w+") as walls, \
            tempfile.TemporaryFile("w+") as pures:  # reports held until their phase ends: no interleaved lines
        os.environ["ROTORLINK_SUITE_DIR"] = shared
        # services/diskcache.py: this suite run's own cache (tests/conftest.py), not the machine's ~/.cache
        os.environ["ROTORLINK_CACHE"], os.environ["ROTORLINK_CACHE_HERMETIC"] = os.path.join(shared, "cache"), "1"
        alone = subprocess.call([sys.executable, "-m", "pytest", "-n", "0", "-m", "alone", *args,  # one worker
                                 *files["alone"]])
        codes = [_verdict("alone", alone, t0)]
        wall = subprocess.Popen(PYTEST[:-1] + [str(WALL_WORKERS), "--dist", "loadgroup", "-m", "wall and not alone",
                                               *args, *files["wall"]],
                                stdout=walls, stderr=subprocess.STDOUT)
        codes.append(_report("wall (1x)", wall, walls, t0))
        t1 = time.monotonic()  # the 1x flights done: the rest, with the pure tests in the CPU it leaves
        pure = subprocess.Popen(PYTEST + ["--dist", "loadscope", "-m", "pure and not wall and not alone", *args,
                                          *files["pure"]], stdout=pures, stderr=subprocess.STDOUT, preexec_fn=_idle)
        codes.append(_verdict("the rest", subprocess.call(PYTEST + [
            "--dist", "loadscope", "-m", "not wall and not pure and not alone", *args, *files["rest"]]), t1))
        codes.append(_report("pure, at idle priority", pure, pures, t0))
    print(f"== suite: {time.monotonic() - t0:.0f} s", flush=True)
    return next((c for c in codes if c), 0)


def _report(name: str, proc: subprocess.Popen, report, started: float) -> int:
    code = proc.wait()
    report.seek(0)
    sys.stdout.write(report.read())
    return _verdict(name, code, started, by="done by ")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
