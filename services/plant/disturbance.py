"""The "virtual disturbance of vibration caused from the engine" (paper §5.1), as a seeded force process.

The paper gives no model, only its effect: PD alone tracks the circle with about 15 cm error in x and 10 cm in y.
Real X-Cell vibration lines are high (27 Hz and up, docs/model.md §4) and the rigid body filters them out, so what
moves the helicopter by decimetres must be slow. The default is the slow part alone: a horizontal acceleration
(world frame, m/s^2) per axis

    d_i(t) = A_i * ramp(t) * sin(w t + phase_i) + noise_i(t)

with ramp(t) a smooth 0 -> 1 over `ramp_s` seconds (a disturbance switched on at full amplitude at t = 0 leaves a
PD-sized transient), phases drawn from the run's seed, and `noise` an optional band-limited (first-order
Gauss-Markov) random force, off by default. Frequency matters: the RCT acts like adaptive integral action and its
residual grows with disturbance frequency (docs/model.md §7); `--set disturbance.freq=0.1` lets a user see that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.seeding import rng


@dataclass(frozen=True)
class DisturbanceConfig:
    enabled: bool = True  # false: no disturbance (--no-disturbance)
    amp_x: float = 0.39  # m/s^2, tuned so PD shows the paper's circle errors (docs/results.md)
    amp_y: float = 0.255  # m/s^2
    freq: float = 0.03  # rad/s (period about 209 s)
    ramp_s: float = 20.0  # s
    noise_std: float = 0.0  # m/s^2, band-limited random part (0 = off)
    noise_tau: float = 5.0  # s, correlation time of the random part

    def __post_init__(self):
        for name in ("amp_x", "amp_y", "freq", "ramp_s", "noise_std"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"disturbance option {name} must be a non-negative number, got {value!r}")
        if not (math.isfinite(self.noise_tau) and self.noise_tau > 0):
            raise ValueError(f"disturbance option noise_tau must be positive, got {self.noise_tau!r}")


class Disturbance:
    """`sample(t)` gives the world-frame acceleration (N, E, D) at the start of each plant step, in order; it does
    not depend on the helicopter's state (services.parts.Disturbance passes it)."""

    def __init__(self, config: DisturbanceConfig, seed: int, dt: float):
        self.config = config
        gen = rng(seed, "disturbance")
        self._phase = (float(gen.uniform(0, 2 * math.pi)), float(gen.uniform(0, 2 * math.pi)))
        self._noise_gen = rng(seed, "disturbance-noise")
        self._noise = [0.0, 0.0]
        self._a = math.exp(-dt / config.noise_tau)
        self._b = config.noise_std * math.sqrt(1.0 - self._a * self._a)

    uses_state = False  # the compiled plant passes None (services/plant/core.py)

    def sample(self, t: float, state=None):
        c = self.config
        if not c.enabled:
            return (0.0, 0.0, 0.0)
        ramp, dx, dy = vibration_at(t, c.amp_x, c.amp_y, c.freq, c.ramp_s, self._phase[0], self._phase[1])
        if c.noise_std > 0:
            n = self._noise_gen.standard_normal(2)
            self._noise[0] = self._a * self._noise[0] + self._b * float(n[0])
            self._noise[1] = self._a * self._noise[1] + self._b * float(n[1])
            dx += ramp * self._noise[0]
            dy += ramp * self._noise[1]
        return (dx, dy, 0.0)

    def compiled_form(self) -> tuple | None:
        """The parameters of `vibration_at` for the compiled plant, which evaluates it in its own loop
        (services/plant/kernel.py); None when the random part is on (its draws stay here)."""
        c = self.config
        if c.noise_std > 0:
            return None
        return (1.0 if c.enabled else 0.0, c.amp_x, c.amp_y, c.freq, c.ramp_s, *self._phase)  # 1: the vibration


def vibration_at(t, amp_x, amp_y, freq, ramp_s, phase_x, phase_y):
    """The slow part at t: (ramp, d_x, d_y), m/s^2. Plain Python that numba also compiles (plant/kernel.py)."""
    x = min(t / ramp_s, 1.0) if ramp_s > 0 else 1.0
    ramp = x * x * (3.0 - 2.0 * x)
    wt = freq * t
    return ramp, amp_x * ramp * math.sin(wt + phase_x), amp_y * ramp * math.sin(wt + phase_y)


def vibration(config: DisturbanceConfig, ctx) -> Disturbance:
    """The built-in engine-vibration disturbance part (services.parts.Disturbance), built with the run's
    services.parts.Context."""
    return Disturbance(config, ctx.seed, ctx.plant_dt)
