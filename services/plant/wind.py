"""A frozen wind field: a smooth force that depends on where the helicopter is, never on when.

Per horizontal axis i (north, east) the acceleration is a sum of M plane waves of one wavelength λ:

    d_i(x, y) = A sqrt(2 / M) sum_j cos(k_ij . (x, y) + phase_ij),   |k_ij| = 2 pi / λ,

with directions and phases drawn from the run's seed (stream "wind-field"), so each axis has spatial rms A. There
is no ramp in time (that would break "the same force at the same place"): a helicopter that starts where the
field is strong meets it at once. A repeated path meets the same force at the same place, lap after lap, which is
what a learner that maps position to force could exploit (docs/disturbances.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.seeding import rng


@dataclass(frozen=True)
class WindFieldConfig:
    wavelength: float = 1.0  # m, of every mode
    amplitude: float = 0.22  # m/s^2, spatial rms per axis: PD flies the circle at 15.3 / 9.6 cm (docs/disturbances.md)
    modes: int = 8  # plane waves per axis

    def __post_init__(self):
        for name, low in (("wavelength", "positive"), ("amplitude", "non-negative")):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and (v > 0 if low == "positive" else v >= 0)
            if not ok:
                raise ValueError(f"{name} must be a {low} number, got {v!r}")
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or not 1 <= self.modes <= 64:
            raise ValueError(f"modes must be an integer in 1..64, got {self.modes!r}")


class WindField:
    """`sample(t, state)`: the world-frame acceleration (north, east, down) in m/s² at the helicopter's position."""

    def __init__(self, config: WindFieldConfig, seed: int):
        self.config = config
        gen = rng(seed, "wind-field")
        k = 2.0 * math.pi / config.wavelength
        self._modes = []  # per axis: (kx, ky, phase) of each wave
        for _ in range(2):
            angle = gen.uniform(0.0, 2.0 * math.pi, config.modes)
            phase = gen.uniform(0.0, 2.0 * math.pi, config.modes)
            self._modes.append([(k * math.cos(a), k * math.sin(a), float(p)) for a, p in zip(angle, phase)])
        self._gain = config.amplitude * math.sqrt(2.0 / config.modes)

    def at(self, x: float, y: float) -> tuple[float, float]:
        """The field (north, east) in m/s² at (x, y) m."""
        g = self._gain
        return tuple(g * sum(math.cos(kx * x + ky * y + p) for kx, ky, p in axis) for axis in self._modes)

    def sample(self, t: float, state):
        dx, dy = self.at(state[0], state[1])
        return (dx, dy, 0.0)

    def compiled_form(self) -> tuple:
        """The field for the compiled plant, which evaluates it in its own loop with field_at
        (services/plant/kernel.py): the gain, the number of modes M, then kx, ky and the phase of each wave,
        north's M first."""
        waves = [v for axis in self._modes for wave in axis for v in wave]
        return (2.0, self._gain, float(self.config.modes), *waves)  # 2: the wind field (kernel.tick_into)


def field_at(x, y, form, o):
    """WindField.at from its compiled form, starting at form[o] (the gain): the same sums in the same order, as
    Python's sum() adds floats (left to right from 0). Plain Python that numba compiles (plant/kernel.py)."""
    g, m = form[o], int(form[o + 1])
    i = o + 2
    north = 0.0
    for _ in range(m):
        north += math.cos(form[i] * x + form[i + 1] * y + form[i + 2])
        i += 3
    east = 0.0
    for _ in range(m):
        east += math.cos(form[i] * x + form[i + 1] * y + form[i + 2])
        i += 3
    return g * north, g * east


def wind_field(config: WindFieldConfig, ctx) -> WindField:
    """The built-in wind-field disturbance part (services.parts.Disturbance)."""
    return WindField(config, ctx.seed)
