"""Compiled kernels where they pay: numba's njit of a plain-Python function, built on first use.

A process that flies many ticks (the in-process loop, a sweep's workers) compiles; a mesh service does not by
default, since numba's import and start-up (about 1 s here, more with a cold cache) would double its start-up
for a few tens of µs per tick. The option `kernels` chooses (docs/performance.md). The kernels are written so
that the compiled and the plain versions give the same results (tests/test_kernels.py bounds the difference).
"""
from __future__ import annotations

KERNELS = ("auto", "compiled", "python")

_enabled = False
_compiled: dict = {}
_registered: set = set()


def wanted(kernels: str, mode: str) -> bool:
    """Whether a run with the option `kernels` in `mode` ("in-process" or "mesh") flies on compiled kernels."""
    return kernels == "compiled" or (kernels == "auto" and mode == "in-process")


def configure(opts) -> None:
    """Set this process's choice from a run's options (every core's factory calls it first)."""
    enable(wanted(opts.kernels, opts.mode))


def enable(on: bool = True) -> None:
    """Compile the kernels of the parts built from now on in this process (or not)."""
    global _enabled
    _enabled = on


def enabled() -> bool:
    return _enabled


def compiled(fn, uses=()):
    """numba's njit(cache=True) of `fn`; `uses`: plain functions it calls, compiled where it calls them."""
    got = _compiled.get(fn)
    if got is None:
        from numba import njit
        from numba.extending import register_jitable

        for dep in uses:
            if dep not in _registered:
                register_jitable(dep)
                _registered.add(dep)
        got = _compiled[fn] = njit(cache=True)(fn)
    return got


def entry(kernel):
    """The compiled code of a kernel already called once, without numba's dispatch on its arguments' types (for
    a 12-tuple that dispatch costs as much as the call): for a per-tick kernel called with the same types every
    time. The kernel itself where it has no single compiled form (plain Python, or several signatures)."""
    overloads = getattr(kernel, "overloads", None)
    if not overloads or len(overloads) != 1:
        return kernel
    return getattr(next(iter(overloads.values())), "entry_point", kernel)
