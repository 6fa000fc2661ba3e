"""Ground baseline `pi`: integral compensation at the ground on the delayed error (a services.parts.Compensator).

The textbook integral term of a PI controller (Åström & Hägglund, *Advanced PID Control*, ISA 2006, ch. 3),
added by the ground to the reference the onboard's PD flies: C_N = ki ∫ e dt, Ċ_N = ki e, with e the error of the
latest fix at its own time (path(t_fix) - fix). Anti-windup by clamping (conditional integration: the integral
stops at max_output). No model of the delay: inside a round trip T an integrator of gain ki is stable only for
about ki T < π/2 (docs/delay-compensation.md §1), which is what `pi-smith` (pi_smith.py) removes.
Blind (the up link silent, or fixes flown in the failsafe): the integral fades towards zero with forget_tau, as
RCT's output does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.ground.core import Fix, PathPoint
from services.plant.params import check_numbers


@dataclass(frozen=True)
class PIConfig:
    """The gains and clamps of pi and pi-smith ([pi], [pi_smith])."""

    ki: float = 0.5  # 1/s, integral gain: C_N = ki ∫ e dt (0 sends no compensation)
    max_output: float = 1.0  # m, clamp on |C_N| per axis: the anti-windup, the integral stops there
    max_rate: float = 0.5  # m/s, clamp on |Ċ_N| per axis
    forget_tau: float = 20.0  # s, while the ground is blind (up link silent, or the failsafe) C_N decays this fast

    def __post_init__(self):
        check_numbers(self, nonnegative=True)
        for name in ("max_output", "max_rate", "forget_tau"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


class Integrator:
    """C (m, per axis) integrating a rate ki e (m/s) over h seconds, the rate clamped to ±max_rate and C to
    ±max_output; `add` returns the rate actually integrated (0 on an axis held at its clamp)."""

    def __init__(self, config: PIConfig):
        self.config = config
        self.c = [0.0, 0.0]

    def add(self, e, h: float) -> tuple[float, float]:
        k, r, m = self.config.ki, self.config.max_rate, self.config.max_output
        rate = [0.0, 0.0]
        for i in range(2):
            new = min(max(self.c[i] + min(max(k * e[i], -r), r) * h, -m), m)
            rate[i] = (new - self.c[i]) / h if h > 0 else 0.0
            self.c[i] = new
        return rate[0], rate[1]

    def fade(self, elapsed_s: float) -> None:
        g = math.exp(-elapsed_s / self.config.forget_tau)
        self.c = [self.c[0] * g, self.c[1] * g]


class PI:
    """The `pi` compensator: each fresh fix adds ki e over the time since the previous one (at most MAX_STEP_S)."""

    MAX_STEP_S = 1.0  # a gap longer than this (an outage) is integrated as 1 s: the error then is not known

    def __init__(self, config: PIConfig, ctx):
        self.integral = Integrator(config)
        self.sample_dt = ctx.sample_dt
        self._t_fix: float | None = None

    def step(self, now: PathPoint, fix: Fix):
        h = self.sample_dt if self._t_fix is None else min(max(fix.t - self._t_fix, 0.0), self.MAX_STEP_S)
        self._t_fix = fix.t
        e = (fix.path.pos[0] - fix.pos[0], fix.path.pos[1] - fix.pos[1])
        rate = self.integral.add(e, h)
        return tuple(self.integral.c), rate

    def fade(self, elapsed_s: float, now: PathPoint):
        self.integral.fade(elapsed_s)
        return tuple(self.integral.c), (0.0, 0.0)
