"""Built-in compensators behind the services.parts.Compensator Protocol.

`error_driven("module:Class")` adapts a compensator written in RCT's own form, `Class(config, seed)` with
`step(xd, vd, ad, e, edot)`, where e and ė are measured against the path at the fix's time. RCT is registered that
way (`register(..., rct_form=True)` in services/parts.py), and so can any other of that form.
"""
from __future__ import annotations

import importlib
import math

from services.ground.core import Fix, PathPoint


class ErrorDriven:
    """(C_N, Ċ_N) from the path now and the error of the latest fix: e = path(t_fix) - fix, ė likewise (m, m/s)."""

    def __init__(self, inner):
        self.inner = inner

    def step(self, now: PathPoint, fix: Fix):
        e = (fix.path.pos[0] - fix.pos[0], fix.path.pos[1] - fix.pos[1])
        edot = (fix.path.vel[0] - fix.vel[0], fix.path.vel[1] - fix.vel[1])
        return self.inner.step(now.pos, now.vel, now.acc, e, edot)

    def fade(self, elapsed_s: float, now: PathPoint):
        """Blind for `elapsed_s` more seconds: a compensator that can leak (RCT) fades with its forget_tau."""
        inner = self.inner
        if not (hasattr(inner, "leak") and hasattr(inner, "predict")):
            return None
        inner.leak(math.exp(-elapsed_s / inner.config.forget_tau))
        return inner.predict(now.pos, now.vel, now.acc)

    def report(self) -> dict:
        inner = self.inner
        return {"diverged": bool(getattr(inner, "diverged", False)), "message": getattr(inner, "last_message", None)}

    def __getattr__(self, name):  # the wrapped compensator's own API (weights(), diverged, ...) stays reachable
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)


def error_driven(dotted: str):
    """A factory (config, ctx) -> ErrorDriven(Class(config, ctx.seed)) for `module:Class` (imported when built)."""
    def factory(config, ctx):  # ctx: services.parts.Context
        module, _, name = dotted.partition(":")
        mod = importlib.import_module(module)
        if hasattr(mod, "configure_torch"):  # torch modules: one thread, reproducible (services/ground/rct.py)
            mod.configure_torch()
        return ErrorDriven(getattr(mod, name)(config, ctx.seed))
    return factory
