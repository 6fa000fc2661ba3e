"""Which cores each service runs on (Linux CPU affinity), chosen by the launcher for a lockstep run.

Measured on 2 cores (docs/performance.md): the lockstep loop is a ping-pong between the plant and the onboard, and
a zenoh hop between two processes on the same core costs about half of one across cores (no cross-core wake-up,
warm caches); the ground and the logger, which only keep up with that pair, are best kept off its core. At start-up
a ground that imports torch is the critical path (about a second of CPU), so it gets a core of its own while the
others import and open their sessions on the rest.

`plan` is pure (service names and the CPUs at hand in, CPU sets out); `pin` applies a set to every thread of the
calling process, so zenoh's runtime threads move with the Python thread.
"""
from __future__ import annotations

import os

PAIR = ("plant", "onboard")  # the lockstep ping-pong: one core


def available() -> list[int]:
    """The CPUs this process may run on, in order."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return []


def plan(names, cpus: list[int], alone_at_start: str | None = None
         ) -> tuple[dict[str, set[int]], dict[str, set[int]]]:
    """(start-up sets, loop sets) per service in `names`; empty dicts (no pinning) with fewer than 2 CPUs.

    Loop: the plant and the onboard on the first CPU; every other service spread over the rest, round robin.
    Start-up: `alone_at_start` (the service with the longest start-up: a ground that imports torch) alone on the
    first CPU and everyone else on the rest; without one, no start-up pinning."""
    names = list(names)
    if len(cpus) < 2:
        return {}, {}
    first, rest = {cpus[0]}, cpus[1:]
    loop: dict[str, set[int]] = {}
    others = [n for n in names if n not in PAIR]
    for n in names:
        if n in PAIR:
            loop[n] = set(first)
    for i, n in enumerate(others):
        loop[n] = {rest[i % len(rest)]}
    start = {} if alone_at_start not in names else \
        {n: (set(first) if n == alone_at_start else set(rest)) for n in names}
    return start, loop


def pin(cpus: set[int] | None) -> bool:
    """Move every thread of this process onto `cpus`; False (and nothing changed) where that is not possible."""
    if not cpus:
        return False
    done = False
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, cpus)
            done = True
        except (AttributeError, OSError):  # a thread that has just ended, or no affinity on this system
            pass
    return done


def current() -> list[int]:
    """The CPUs any thread of this process may run on (after `pin`: the pinned set), for the done report."""
    out: set[int] = set()
    for tid in _threads():
        try:
            out |= os.sched_getaffinity(tid)
        except (AttributeError, OSError):
            pass
    return sorted(out)


def parse(text: str | None) -> set[int] | None:
    """'0+2' -> {0, 2} (the --cpus argument); None or '' -> None. ValueError names a bad entry."""
    if not text:
        return None
    try:
        out = {int(c) for c in text.split("+")}
    except ValueError:
        raise ValueError(f"--cpus {text!r}: expected CPU numbers joined by '+', e.g. 0+1") from None
    if any(c < 0 for c in out):
        raise ValueError(f"--cpus {text!r}: CPU numbers are >= 0")
    return out


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread only
        return [0]


def format_set(cpus: set[int]) -> str:
    return "+".join(str(c) for c in sorted(cpus))
