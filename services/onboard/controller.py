"""Onboard controller: LQR velocity loop + position P loop (eqs. 13-14) = the paper's PD, with eq. (16).

Per horizontal axis the position loop turns the (compensated) position error into a velocity reference,
    v_ref = v_d + C_N_dot + kp (x_d + C_N - x),
so the LQR's velocity feedback is the kD e_dot term and kp times its velocity gain is the kP e term of (14);
C_N and its rate enter exactly as eq. (16) says (zero when no compensation has been received).
The command computed at tick k is applied from tick k + delay (the actuation delay, RunOptions.actuation_delay);
the LQR design accounts for it and the controller remembers the commands in flight.
Altitude and heading are held by simple PD loops on collective and pedal, with gains set from the same linear
model (natural frequencies below). All outputs are saturated to the actuator limits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.plant.model import Helicopter, world_velocity
from services.state import State

from .linear import LQR_STATES, Q_DEFAULT, R_DEFAULT, Design, design


@dataclass(frozen=True)
class ControllerConfig:
    kp: float = 1.0  # position loop gain, 1/s (docs/model.md §7)
    v_max: float = 1.0  # m/s, bound on the velocity reference (protects against large errors)
    alt_wn: float = 2.0  # rad/s, altitude hold natural frequency (damping 1)
    yaw_wn: float = 4.0  # rad/s, heading hold natural frequency (damping 1)
    link_timeout: float = 0.5  # s without a new path message (arrival gap, not age) before the failsafe
    path: str = "link"  # the path flown: "link" (the ground's) or "mission" (the one on board; C_N still added)
    fallback_tau: float = 2.0  # s for the ground's compensation to fade out in the failsafe, and back in after
    # LQR weights (services/onboard/linear.py): Q on [theta phi q p u v] (rad, rad/s, m/s), R on [lat lon] (rad).
    q: tuple = Q_DEFAULT
    r: float = R_DEFAULT

    def __post_init__(self):
        for name in ("kp", "v_max", "alt_wn", "yaw_wn", "r", "link_timeout", "fallback_tau"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"controller option {name} must be a positive number, got {value!r}")
        if self.path not in ("link", "mission"):
            raise ValueError(f"controller option path must be 'link' or 'mission', got {self.path!r}")
        q = self.q
        if not isinstance(q, (list, tuple)) or len(q) != 6 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0 for v in q):
            raise ValueError(f"controller option q must be 6 non-negative weights (theta phi q p u v), got {q!r}")
        object.__setattr__(self, "q", tuple(float(v) for v in q))


class Reference:
    """What the onboard flies to: the desired path sample and the compensation (mutable, reused)."""

    __slots__ = ("x_d", "y_d", "z_d", "vx_d", "vy_d", "cn_x", "cn_y", "cn_dot_x", "cn_dot_y")

    def __init__(self, x_d=0.0, y_d=0.0, z_d=0.0, vx_d=0.0, vy_d=0.0,
                 cn_x=0.0, cn_y=0.0, cn_dot_x=0.0, cn_dot_y=0.0):
        self.x_d, self.y_d, self.z_d, self.vx_d, self.vy_d = x_d, y_d, z_d, vx_d, vy_d
        self.cn_x, self.cn_y, self.cn_dot_x, self.cn_dot_y = cn_x, cn_y, cn_dot_x, cn_dot_y


class OnboardController:
    def __init__(self, heli: Helicopter | None = None, dt: float = 0.02,
                 config: ControllerConfig | None = None, lin: Design | None = None, delay: int = 0):
        self.heli = heli or Helicopter()
        self.config = config or ControllerConfig()
        self.design = lin or design(self.heli, dt, q=self.config.q, r=self.config.r, delay=delay)
        d = self.design
        self.dt = dt
        self._K = [[float(v) for v in row[:6]] for row in d.K]
        # Gains on the commands still in flight (oldest first) and those commands as deviations from trim.
        self._Ku = [[float(v) for v in row[6:]] for row in d.K]
        self._in_flight = [0.0] * (2 * d.delay)
        self._trim_x = [d.trim_state[i] for i in LQR_STATES]  # theta phi q p u v
        self._trim_u = tuple(float(v) for v in d.trim_controls)
        # Collective and pedal control effectiveness on w' and r' from the full linear model.
        b_col = float(d.B_full[5, 2])
        b_ped = float(d.B_full[11, 3])
        wn = self.config.alt_wn
        self._kz, self._kvz = wn * wn / b_col, 2.0 * wn / b_col
        wn = self.config.yaw_wn
        self._kpsi, self._kr = wn * wn / b_ped, 2.0 * wn / b_ped
        self._limits = self.heli.limits

    def command(self, s: State, ref: Reference):
        """Controls (lat, lon, col, ped), saturated, for plant state `s` (services.state) and reference `ref`."""
        cfg = self.config
        kp = cfg.kp
        x, y, z, u, v, _, phi, theta, psi, p, q, r = s
        vN, vE, vD = world_velocity(s)
        vrn = ref.vx_d + ref.cn_dot_x + kp * (ref.x_d + ref.cn_x - x)
        vre = ref.vy_d + ref.cn_dot_y + kp * (ref.y_d + ref.cn_y - y)
        speed = math.hypot(vrn, vre)
        if speed > cfg.v_max:
            vrn, vre = vrn * cfg.v_max / speed, vre * cfg.v_max / speed
        cp, sp = math.cos(psi), math.sin(psi)
        u_ref = cp * vrn + sp * vre
        v_ref = -sp * vrn + cp * vre
        t = self._trim_x
        dx = (theta - t[0], phi - t[1], q - t[2], p - t[3], u - t[4] - u_ref, v - t[5] - v_ref)
        k0, k1 = self._K
        lat = self._trim_u[0] - sum(k * e for k, e in zip(k0, dx))
        lon = self._trim_u[1] - sum(k * e for k, e in zip(k1, dx))
        hist = self._in_flight
        if hist:
            lat -= sum(k * e for k, e in zip(self._Ku[0], hist))
            lon -= sum(k * e for k, e in zip(self._Ku[1], hist))
        # Altitude (z down) and heading: w' = b_col dcol, r' = b_ped dped.
        col = self._trim_u[2] - self._kz * (z - ref.z_d) - self._kvz * vD
        dpsi = (psi + math.pi) % (2.0 * math.pi) - math.pi
        ped = self._trim_u[3] - self._kpsi * dpsi - self._kr * r
        lim = self._limits
        lat, lon = _clip(lat, lim[0]), _clip(lon, lim[1])
        if hist:  # this command joins the ones in flight (what the plant will actually get)
            del hist[:2]
            hist += (lat - self._trim_u[0], lon - self._trim_u[1])
        return (lat, lon, _clip(col, lim[2]), _clip(ped, lim[3]))


def _clip(value, limit):
    return -limit if value < -limit else limit if value > limit else value


def lqr_pd(config: ControllerConfig, ctx) -> OnboardController:
    """The built-in onboard controller part (services.parts.OnboardController), built with the run's
    services.parts.Context."""
    return OnboardController(Helicopter(ctx.plant, ctx.plant_dt), ctx.dt, config, delay=ctx.actuation_delay)
