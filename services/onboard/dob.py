"""`onboard_controller = "dob"`: lqr-pd with a disturbance observer on the horizontal axes (Ohishi's DOB).

Ohishi, Nakao, Ohnishi & Miyachi, "Microprocessor-controlled DC motor for load-insensitive position servo
system", IEEE Trans. Ind. Electron. 34(1), 1987: the disturbance is the difference between the measured and the
nominal model's response, seen through a low-pass Q-filter, and is cancelled at the input. Here the nominal model
is the project's hover model (services/onboard/linear.py), per body axis (u, v):

    raw_k = (v_k - v_{k-1}) / dt - (A x_{k-1} + B delta_{k-1})_{u,v},   d_k = a d_{k-1} + (1 - a) raw_k,

with delta the cyclic the plant flew over that tick (after the actuation delay) and a = exp(-dt / tau): Q(s) =
1 / (tau s + 1). A force enters the velocity rows, not the input, so it is cancelled where the model says its
equilibrium lies: the attitude and cyclic (theta, phi, lat, lon) at which A x + B delta + E d = 0 with the rates
and velocities at rest. lqr-pd then flies about that equilibrium (its attitude error is taken from it, the
equilibrium cyclic is fed forward), so a constant force leaves no steady error. The estimate is bounded by d_max.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.plant.model import Helicopter, world_velocity

from .baseline import Cyclic, Holds
from .controller import ControllerConfig
from .linear import LQR_STATES, design


@dataclass(frozen=True)
class DOBConfig:
    tau: float = 1.0  # s, the Q-filter's time constant: the observer's bandwidth is 1/tau (the main gain)
    d_max: float = 3.0  # m/s^2, bound on each axis of the estimate it cancels

    def __post_init__(self):
        for name in ("tau", "d_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")


class DOB:
    def __init__(self, heli: Helicopter, dt: float, onboard: ControllerConfig, config: DOBConfig, delay: int):
        self.dt = dt
        self.config = config
        self.onboard = onboard
        self.design = lin = design(heli, dt, q=onboard.q, r=onboard.r, delay=delay)
        self._trim_x = [lin.trim_state[i] for i in LQR_STATES]
        self.cyclic = Cyclic(lin.K, 6, delay, lin.trim_controls, heli.limits)
        self.holds = Holds(lin, onboard.alt_wn, onboard.yaw_wn, lin.trim_controls, heli.limits)
        self._rows = lin.A[4:6].tolist(), lin.B[4:6].tolist()  # the nominal u', v'
        # Equilibrium (theta, phi, lat, lon) per unit force on u' and v': rows q' p' u' v' of [A_att B] y = -E d.
        N = np.hstack([lin.A[2:6, 0:2], lin.B[2:6]])
        E = np.zeros((4, 2))
        E[2, 0] = E[3, 1] = 1.0
        self._eq = (-np.linalg.solve(N, E)).tolist()
        self._a = math.exp(-dt / config.tau)
        self.estimate = (0.0, 0.0)  # m/s^2, body u and v axes
        self._last = None  # (u, v) and the nominal (u', v') of the last tick

    def _observe(self, u: float, v: float) -> None:
        if self._last is not None:
            (u0, v0), (fu, fv) = self._last
            a, m = self._a, self.config.d_max
            raw = ((u - u0) / self.dt - fu, (v - v0) / self.dt - fv)
            self.estimate = tuple(min(max(a * d + (1 - a) * x, -m), m) for d, x in zip(self.estimate, raw))

    def command(self, s, ref):
        cfg = self.onboard
        x, y, z, u, v, _, phi, theta, psi, p, q, r = s
        t = self._trim_x
        dev = (theta - t[0], phi - t[1], q - t[2], p - t[3], u - t[4], v - t[5])
        self._observe(u, v)
        du, dv = self.estimate
        eq = [row[0] * du + row[1] * dv for row in self._eq]  # theta, phi, lat, lon of the equilibrium
        vrn = ref.vx_d + ref.cn_dot_x + cfg.kp * (ref.x_d + ref.cn_x - x)
        vre = ref.vy_d + ref.cn_dot_y + cfg.kp * (ref.y_d + ref.cn_y - y)
        speed = math.hypot(vrn, vre)
        if speed > cfg.v_max:
            vrn, vre = vrn * cfg.v_max / speed, vre * cfg.v_max / speed
        cp, sp = math.cos(psi), math.sin(psi)
        zs = (dev[0] - eq[0], dev[1] - eq[1], dev[2], dev[3],
              dev[4] - (cp * vrn + sp * vre), dev[5] - (-sp * vrn + cp * vre))
        lat, lon = self.cyclic(zs, (eq[2], eq[3]))
        A, B = self._rows
        applied = self.cyclic.applied
        self._last = ((u, v), tuple(sum(k * e for k, e in zip(a, dev)) + b[0] * applied[0] + b[1] * applied[1]
                                    for a, b in zip(A, B)))
        col, ped = self.holds(z, ref.z_d, world_velocity(s)[2], psi, r)
        return (lat, lon, col, ped)


def dob(config: DOBConfig, ctx) -> DOB:
    """The built-in dob part (services.parts.OnboardController); [onboard] gives its lqr-pd and holds."""
    return DOB(Helicopter(ctx.plant, ctx.plant_dt), ctx.dt, ctx.onboard, config, ctx.actuation_delay)
