"""Dryden turbulence at low altitude (MIL-F-8785C, §3.7; the same forms as MIL-HDBK-1797): a random gust force
that never repeats, the floor no learner can beat.

Low altitude (10 ft <= h <= 1000 ft, h in ft): sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823
h)^0.4, L_u = L_v = h / (0.177 + 0.000823 h)^1.2. The gusts are a frozen field carried past the hovering
helicopter by the mean wind V (Taylor's hypothesis), V = W20 ln(h / z0) / ln(20 ft / z0) with z0 = 0.15 ft (the
standard's log profile). Their one-sided spectra in rad/s:

    Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)
    Phi_v(w) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2

u along the mean wind (north), v across it (east); the vertical gust is left out (the force is horizontal, as the
errors scored are). Each is the output of its shaping filter driven by white noise, discretised exactly at the
plant step (Van Loan) and scaled to its variance. The gust becomes a force through the model's own fuselage
drag, X_fus = -(rho S_x / 2) u V_inf (services/plant/model.py), linearised in the relative wind: with the mean
wind V along the nose and the hover downwash v_i, V_inf = sqrt(V^2 + v_i^2) and

    a_x = (rho S_x / 2m) (V_inf + V^2 / V_inf) u_g,   a_y = (rho S_y / 2m) V_inf v_g   (m/s^2, world = body at psi 0).

The mean wind's own steady push is not part of it (a constant force, which any integrator removes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FT = 0.3048  # m
Z0_FT = 0.15  # ft, the standard's surface roughness for the wind profile
BLOCK = 4096  # noise drawn this many steps at a time


@dataclass(frozen=True)
class TurbulenceConfig:
    wind_speed: float = 5.0  # m/s, W20: mean wind 20 ft (6.1 m) above ground; sets the intensities
    altitude: float = 10.0  # m above ground, 3.05..304.8 (the standard's low-altitude range)

    def __post_init__(self):
        v, h = self.wind_speed, self.altitude
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"wind_speed must be a positive number of m/s, got {v!r}")
        if isinstance(h, bool) or not (isinstance(h, (int, float)) and 10 * FT <= h <= 1000 * FT):
            raise ValueError(f"altitude must be between {10 * FT:.2f} and {1000 * FT:.1f} m, got {h!r}")


@dataclass(frozen=True)
class Dryden:
    """The gust model's numbers: sigma (m/s), L (m), V (m/s)."""

    sigma_u: float
    sigma_v: float
    L_u: float
    L_v: float
    V: float

    @classmethod
    def low_altitude(cls, c: TurbulenceConfig) -> "Dryden":
        h = c.altitude / FT
        base = 0.177 + 0.000823 * h
        sigma_w = 0.1 * c.wind_speed
        sigma = sigma_w / base ** 0.4
        L = h / base ** 1.2 * FT
        V = c.wind_speed * math.log(h / Z0_FT) / math.log(20.0 / Z0_FT)
        return cls(sigma, sigma, L, L, V)

    def psd(self, w):
        """(Phi_u, Phi_v): the one-sided spectra, (m/s)^2 per rad/s, at w rad/s."""
        w = np.asarray(w, dtype=float)
        a, b = self.L_u * w / self.V, self.L_v * w / self.V
        pu = self.sigma_u ** 2 * 2 * self.L_u / (math.pi * self.V) / (1 + a * a)
        pv = self.sigma_v ** 2 * self.L_v / (math.pi * self.V) * (1 + 3 * b * b) / (1 + b * b) ** 2
        return pu, pv


def _shaping(dryden: Dryden):
    """State-space (A, B, C) of the two shaping filters, x = [u; v1, v2], white noise of unit intensity in."""
    tu, tv = dryden.L_u / dryden.V, dryden.L_v / dryden.V
    A = np.array([[-1 / tu, 0, 0], [0, 0, 1], [0, -1 / tv ** 2, -2 / tv]])
    B = np.array([[1.0, 0], [0, 0], [0, 1.0]])
    C = np.array([[1.0, 0, 0], [0, 1 / tv ** 2, math.sqrt(3) / tv]])  # v: (1 + sqrt3 tv s) / (tv s + 1)^2
    return A, B, C


def discretise(A, B, dt: float):
    """Exact discretisation of x' = A x + B w (w white, unit intensity): (Ad, Qd) by Van Loan's method."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    E = expm(M * dt)
    Ad = E[n:, n:].T
    return Ad, Ad @ E[:n, n:]


class Turbulence:
    """`sample(t, state)`: the gust force (north, east, down) in m/s², one plant step per call, in time order."""

    def __init__(self, config: TurbulenceConfig, plant, dt: float, gen: np.random.Generator):
        from scipy.linalg import solve_discrete_lyapunov

        self.config = config
        self.dryden = d = Dryden.low_altitude(config)
        A, B, C = _shaping(d)
        Ad, Qd = discretise(A, B, dt)
        P = solve_discrete_lyapunov(Ad, Qd)  # stationary covariance: start in it, scale the outputs to sigma
        scale = np.array([d.sigma_u, d.sigma_v]) / np.sqrt(np.diag(C @ P @ C.T))
        self._Ad, self._L = Ad, np.linalg.cholesky(Qd)
        self._C = scale[:, None] * C
        self._gen = gen
        self._x = np.linalg.cholesky(P) @ gen.standard_normal(3)
        v_inf = math.hypot(d.V, plant.v_induced_hover)
        k = 0.5 * plant.rho / plant.m
        self.drag = (k * plant.S_x * (v_inf + d.V ** 2 / v_inf), k * plant.S_y * v_inf)  # 1/s
        self._noise = np.empty((0, 3))
        self._i = 0

    def gust(self) -> tuple[float, float]:
        """Advance one plant step; the gust velocity (u_g, v_g) in m/s."""
        if self._i == len(self._noise):
            self._noise = self._gen.standard_normal((BLOCK, 3)) @ self._L.T
            self._i = 0
        self._x = self._Ad @ self._x + self._noise[self._i]
        self._i += 1
        g = self._C @ self._x
        return float(g[0]), float(g[1])

    def sample(self, t: float, state):
        u, v = self.gust()
        return (self.drag[0] * u, self.drag[1] * v, 0.0)


def turbulence(config: TurbulenceConfig, ctx) -> Turbulence:
    """The built-in turbulence part (services.parts.Disturbance), seeded from the run's seed ("turbulence")."""
    return Turbulence(config, ctx.plant, ctx.plant_dt, ctx.rng("turbulence"))
