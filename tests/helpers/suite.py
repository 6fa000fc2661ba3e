"""`make test`: the suite on 2 cores in two pytest sessions side by side, extra pytest arguments passed to each
(docs/testing.md).

1. The 1x flights (tests marked `wall`), two at a time. They mostly sleep; their aircraft (plant and
   onboard) run at real-time priority (SCHED_FIFO, services/mesh/shell.py), so the CPU-bound tests beside them
   cannot make them miss a deadline.
2. Every other test, on both cores, from the start: the tests that start processes (the mesh, the launcher, the
   logger, dask) and the tests marked `pure` (computed in the test process only).

Until stop 27 the 1x flights ran first with nothing beside them (the aircraft at nice -10 missed deadlines beside
CPU-bound tests), and the rest only after them: 400 s, of which 188 s the 1x phases alone on a machine 60 % idle.

Each session collects only the test files that can hold its tests (`phase_files`: collecting every file costs a
pytest process about 7 CPU-s, most of it imports: torch, scipy, hypothesis), unless ARGS name files themselves.
The sessions share one directory for the flights the suite flies once (tests/conftest.py). Exit 0 when both
passed or had nothing selected (pytest's 5), else the first failing one's code."""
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
    """The test files each phase collects: a file that mentions `mark.wall` or `mark.pure` is collected by that
    phase; every file is collected by the rest unless its whole module is marked pure or wall
    (`pytestmark = pytest.mark.pure`). A superset of each phase's tests: its -m expression still selects them."""
    out: dict[str, list[str]] = {"wall": [], "pure": [], "rest": []}
    for path in sorted(glob.glob(os.path.join(tests, "test_*.py"))):
        with open(path) as f:
            text = f.read()
        for mark in ("wall", "pure"):
            if f"mark.{mark}" in text:
                out[mark].append(path)
        if not {m.group(1) for m in MODULE_MARK.finditer(text)} & {"pure", "wall"}:
            out["rest"].append(path)
    return out


def _names_files(args: list[str]) -> bool:
    return any(os.path.exists(a.split("::")[0]) for a in args if not a.startswith("-"))


def _verdict(name: str, code: int, started: float, by: str = "") -> int:
    print(f"== {name}: exit {code}, {by}{time.monotonic() - started:.0f} s", flush=True)
    return 0 if code == NOTHING_SELECTED else code


def main(args: list[str]) -> int:
    # loadgroup: a 1x flight read by several tests stays on the worker of its xdist_group mark; loadscope: a
    # module-scoped flight stays on one worker.
    t0 = time.monotonic()
    files = phase_files() if not _names_files(args) else {name: [] for name in ("wall", "pure", "rest")}
    flights = files["wall"]
    others = sorted(set(files["rest"] + files["pure"]))
    with tempfile.TemporaryDirectory(prefix="rotorlink-suite-") as shared, tempfile.TemporaryFile("w+") as walls, \
            tempfile.TemporaryFile("w+") as rest:  # reports held until their session ends: no interleaved lines
        os.environ["ROTORLINK_SUITE_DIR"] = shared
        # Compiled modules kept in __pycache__ (.gitignore): a machine that sets PYTHONDONTWRITEBYTECODE would
        # otherwise compile the project in every service process and rewrite every test file's asserts in every
        # worker (about 5 CPU-s per worker).
        os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
        # services/diskcache.py: this suite run's own cache (tests/conftest.py), not the machine's ~/.cache
        os.environ["ROTORLINK_CACHE"], os.environ["ROTORLINK_CACHE_HERMETIC"] = os.path.join(shared, "cache"), "1"
        wall = subprocess.Popen(PYTEST[:-1] + [str(WALL_WORKERS), "--dist", "loadgroup", "-m", "wall",
                                               *args, *flights], stdout=walls, stderr=subprocess.STDOUT)
        other = subprocess.Popen(PYTEST + ["--dist", "loadscope", "-m", "not wall", *args, *others],
                                 stdout=rest, stderr=subprocess.STDOUT)
        codes = [_report("1x flights", wall, walls, t0), _report("the rest", other, rest, t0)]
    print(f"== suite: {time.monotonic() - t0:.0f} s", flush=True)
    return next((c for c in codes if c), 0)


def _report(name: str, proc: subprocess.Popen, report, started: float) -> int:
    code = proc.wait()
    report.seek(0)
    sys.stdout.write(report.read())
    return _verdict(name, code, started, by="done by ")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
