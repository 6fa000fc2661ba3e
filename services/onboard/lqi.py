"""`onboard_controller = "lqi"`: LQR with integral action on the position error (LQI).

The textbook servo design (Young & Willems, "An approach to the linear multivariable servomechanism problem",
Int. J. Control 15, 1972; MATLAB's `lqi`): the hover model of services/onboard/linear.py, x = [theta phi q p u v],
is augmented with the position error e = p - p_d (p' = (u, v) at hover) and its integral, all in error
coordinates (the velocity state is u - v_d), then discretised with the actuation delay and given one discrete LQR:

    z = [theta phi q p (u - v_d,x) (v - v_d,y) e_x e_y int e_x int e_y],  (lat, lon) = trim - K z,
    Q = diag([onboard] q, q_pos, q_pos, q_int, q_int),  R = [onboard] r I.

The ground's C_N enters as in eq. (16): p_d = x_d + C_N, v_d = v_d + C_N'. Anti-windup by clamping: the integral
stops while the cyclic saturates, and each axis is bounded by i_max. The position error fed back is bounded by
e_max (as lqr-pd bounds its velocity reference). Errors are taken in body axes at the heading psi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.plant.model import Helicopter, world_velocity

from .baseline import Cyclic, Holds
from .controller import ControllerConfig
from .linear import LQR_STATES, augmented, design, dlqr


@dataclass(frozen=True)
class LQIConfig:
    q_pos: float = 1.0  # LQR weight on the position error, 1/m^2
    q_int: float = 0.1  # LQR weight on its integral, 1/(m s)^2: the main gain
    i_max: float = 2.0  # m s, bound on each axis's integral (anti-windup)
    e_max: float = 1.0  # m, bound on the position error fed back

    def __post_init__(self):
        for name in ("q_pos", "q_int", "i_max", "e_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {v!r}")
        if self.e_max == 0:
            raise ValueError("e_max must be positive, got 0")


def lqi_gain(A, B, dt: float, delay: int, q, r: float, q_pos: float, q_int: float) -> np.ndarray:
    """The discrete LQR gain (2 x (10 + 2 delay)) on [x, e, int e, commands in flight]."""
    Aa = np.zeros((10, 10))
    Aa[:6, :6] = A
    Aa[6, 4] = Aa[7, 5] = 1.0  # e' = velocity error
    Aa[8, 6] = Aa[9, 7] = 1.0  # (int e)' = e
    Ba = np.zeros((10, 2))
    Ba[:6] = B
    Az, Bz = augmented(Aa, Ba, dt, delay)
    Q = np.zeros((Az.shape[0],) * 2)
    Q[:10, :10] = np.diag([*q, q_pos, q_pos, q_int, q_int])
    return dlqr(Az, Bz, Q, r * np.eye(2))


class LQI:
    def __init__(self, heli: Helicopter, dt: float, onboard: ControllerConfig, config: LQIConfig, delay: int):
        self.dt = dt
        self.config = config
        self.design = lin = design(heli, dt, q=onboard.q, r=onboard.r)  # the hover model and trim
        self.K = lqi_gain(lin.A, lin.B, dt, delay, onboard.q, onboard.r, config.q_pos, config.q_int)
        self._trim_x = [lin.trim_state[i] for i in LQR_STATES]
        self.cyclic = Cyclic(self.K, 10, delay, lin.trim_controls, heli.limits)
        self.holds = Holds(lin, onboard.alt_wn, onboard.yaw_wn, lin.trim_controls, heli.limits)
        self.integral = [0.0, 0.0]  # m s, world north and east

    def command(self, s, ref):
        c = self.config
        x, y, z, u, v, _, phi, theta, psi, p, q, r = s
        ex, ey = x - ref.x_d - ref.cn_x, y - ref.y_d - ref.cn_y
        size = math.hypot(ex, ey)
        if size > c.e_max:
            ex, ey = ex * c.e_max / size, ey * c.e_max / size
        vxd, vyd = ref.vx_d + ref.cn_dot_x, ref.vy_d + ref.cn_dot_y
        cp, sp = math.cos(psi), math.sin(psi)
        ix, iy = self.integral
        t = self._trim_x
        zs = (theta - t[0], phi - t[1], q - t[2], p - t[3],
              u - t[4] - (cp * vxd + sp * vyd), v - t[5] - (-sp * vxd + cp * vyd),
              cp * ex + sp * ey, -sp * ex + cp * ey, cp * ix + sp * iy, -sp * ix + cp * iy)
        lat, lon = self.cyclic(zs)
        if not self.cyclic.saturated:
            m = c.i_max
            self.integral = [min(max(ix + self.dt * ex, -m), m), min(max(iy + self.dt * ey, -m), m)]
        col, ped = self.holds(z, ref.z_d, world_velocity(s)[2], psi, r)
        return (lat, lon, col, ped)


def lqi(config: LQIConfig, ctx) -> LQI:
    """The built-in lqi part (services.parts.OnboardController); [onboard] gives its inner weights and holds."""
    return LQI(Helicopter(ctx.plant, ctx.plant_dt), ctx.dt, ctx.onboard, config, ctx.actuation_delay)
