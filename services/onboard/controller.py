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

import functools
import math
from dataclasses import dataclass

import numpy as np

from services import jit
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
        K = [[float(v) for v in row[:6]] for row in d.K]
        # Gains on the commands still in flight (oldest first), lat's then lon's, and those commands as deviations
        # from trim.
        self._Ku = [float(v) for row in d.K for v in row[6:]]
        self._in_flight = [0.0] * (2 * d.delay)
        trim_x = [float(d.trim_state[i]) for i in LQR_STATES]  # theta phi q p u v
        trim_u = [float(v) for v in d.trim_controls]
        # Collective and pedal control effectiveness on w' and r' from the full linear model.
        b_col = float(d.B_full[5, 2])
        b_ped = float(d.B_full[11, 3])
        wn = self.config.alt_wn
        kz, kvz = wn * wn / b_col, 2.0 * wn / b_col
        wn = self.config.yaw_wn
        kpsi, kr = wn * wn / b_ped, 2.0 * wn / b_ped
        # What lqr_pd_law reads, in its order: trim state and controls, K's two rows, the holds' gains, limits.
        self._g = (*trim_x, *trim_u, *K[0], *K[1], kz, kvz, kpsi, kr, *self.heli.limits)
        self._law = lqr_pd_law

    def command(self, s: State, ref: Reference):
        """Controls (lat, lon, col, ped), saturated, for plant state `s` (services.state) and reference `ref`."""
        cfg = self.config
        kp = cfg.kp
        x, y, z, u, v, w, phi, theta, psi, p, q, r = s
        vrn = ref.vx_d + ref.cn_dot_x + kp * (ref.x_d + ref.cn_x - x)
        vre = ref.vy_d + ref.cn_dot_y + kp * (ref.y_d + ref.cn_y - y)
        speed = math.hypot(vrn, vre)  # here, not in the law: numba's hypot differs from Python's in the last bit
        if speed > cfg.v_max:
            vrn, vre = vrn * cfg.v_max / speed, vre * cfg.v_max / speed
        return self._law(z, u, v, w, phi, theta, psi, p, q, r, vrn, vre, ref.z_d, self._g, self._Ku, self._in_flight)

    def compile(self) -> None:
        """Run the law compiled (services/jit.py): the same operations in the same order, so the same bits."""
        self._law = jit.compiled(lqr_pd_law, uses=(_clip,))
        self._g, self._Ku = np.array(self._g), np.array(self._Ku, dtype=float)
        self._in_flight = np.array(self._in_flight, dtype=float)
        self._law(*[0.0] * 13, self._g, self._Ku, self._in_flight.copy())  # loaded here, not in the flight's loop

    def fused(self, hold_s: float):
        """The onboard's steady tick as one compiled call, `tick(rv, fv, s, ticks)` (lqr_pd_tick), for a
        controller that has been compiled; None if it has not."""
        if isinstance(self._g, tuple):
            return None
        kernel = jit.compiled(lqr_pd_tick, uses=(_clip, lqr_pd_law, py_hypot, world_velocity))
        c = np.array((self.dt, hold_s, self.config.kp, self.config.v_max), dtype=float)
        g, Ku, hist = self._g, self._Ku, self._in_flight
        kernel(c, g, Ku, hist.copy(), np.zeros(9), np.zeros(9), (0.0,) * 12, 0)  # loaded here (compile above)
        return functools.partial(jit.entry(kernel), c, g, Ku, hist)


def lqr_pd_law(z, u, v, w, phi, theta, psi, p, q, r, vrn, vre, z_d, g, Ku, hist):
    """The LQR velocity loop and the altitude and heading holds: (lat, lon, col, ped), saturated, from the state,
    the world velocity reference (vrn, vre, m/s) and the desired altitude z_d (m, down). g: OnboardController._g.
    Ku: the gains on the commands in flight, lat's then lon's; hist: those commands (deviations from trim,
    oldest first), updated in place. Plain Python that numba also compiles: keep the order of operations."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    vD = -st * u + sf * ct * v + cf * ct * w  # world_velocity's down component
    u_ref = cp * vrn + sp * vre
    v_ref = -sp * vrn + cp * vre
    e0, e1, e2, e3 = theta - g[0], phi - g[1], q - g[2], p - g[3]
    e4, e5 = u - g[4] - u_ref, v - g[5] - v_ref
    # The sums written out, left to right: the order sum() uses (a third of its cost in Python).
    lat = g[6] - (g[10] * e0 + g[11] * e1 + g[12] * e2 + g[13] * e3 + g[14] * e4 + g[15] * e5)
    lon = g[7] - (g[16] * e0 + g[17] * e1 + g[18] * e2 + g[19] * e3 + g[20] * e4 + g[21] * e5)
    n = len(hist)
    if n:
        a = b = 0.0
        for i in range(n):
            a += Ku[i] * hist[i]
            b += Ku[n + i] * hist[i]
        lat -= a
        lon -= b
    # Altitude (z down) and heading: w' = b_col dcol, r' = b_ped dped.
    col = g[8] - g[22] * (z - z_d) - g[23] * vD
    dpsi = (psi + math.pi) % (2.0 * math.pi) - math.pi
    ped = g[9] - g[24] * dpsi - g[25] * r
    lat, lon = _clip(lat, g[26]), _clip(lon, g[27])
    if n:  # this command joins the ones in flight (what the plant will actually get)
        for i in range(n - 2):
            hist[i] = hist[i + 2]
        hist[n - 2] = lat - g[6]
        hist[n - 1] = lon - g[7]
    return (lat, lon, _clip(col, g[28]), _clip(ped, g[29]))


def _clip(value, limit):
    return -limit if value < -limit else limit if value > limit else value


def lqr_pd_tick(c, g, Ku, hist, rv, fv, s, ticks):
    """The onboard's steady tick (services/onboard/core.py) in one call: the last path message carried along its
    rates for `ticks` control ticks (at most c[1] s), then command()'s velocity reference and lqr_pd_law. s: the
    state (12, services.state); rv: the message's x_d y_d z_d vx_d vy_d cn_x cn_y cn_dot_x cn_dot_y; c: dt (s),
    hold (s), kp (1/s), v_max (m/s); fv: the reference flown, written in rv's order. Returns the controls, the
    compensation flown (m) and the world velocity (m/s, the fix's). Plain Python that numba also compiles: keep
    the order of operations."""
    x, y, z, u, v, w, phi, theta, psi, p, q, r = s
    t = ticks * c[0]
    tau = c[1] if c[1] < t else t  # min(t, hold), as Python's min picks
    fv[0], fv[1], fv[2] = rv[0] + rv[3] * tau, rv[1] + rv[4] * tau, rv[2]
    fv[3], fv[4] = rv[3], rv[4]
    fv[5], fv[6] = rv[5] + rv[7] * tau, rv[6] + rv[8] * tau
    fv[7], fv[8] = rv[7], rv[8]
    kp, v_max = c[2], c[3]
    vrn = fv[3] + fv[7] + kp * (fv[0] + fv[5] - x)
    vre = fv[4] + fv[8] + kp * (fv[1] + fv[6] - y)
    speed = py_hypot(vrn, vre)
    if speed > v_max:
        vrn, vre = vrn * v_max / speed, vre * v_max / speed
    lat, lon, col, ped = lqr_pd_law(z, u, v, w, phi, theta, psi, p, q, r, vrn, vre, fv[2], g, Ku, hist)
    vn, ve, vd = world_velocity(s)
    return lat, lon, col, ped, fv[5], fv[6], vn, ve, vd


_T27 = 134217729.0  # 2**27 + 1, Veltkamp's constant: splits a double into two halves


def py_hypot(a, b):
    """math.hypot(a, b) as CPython 3.11 computes it (vector_norm: a scaled sum of squares in double-double, then
    one correction of the root), for numba, whose hypot is libm's and differs in the last bit for about 0.2 % of
    inputs. tests/test_kernels.py holds it to Python's bits."""
    a, b = abs(a), abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    big = a if a > b else b
    if big == 0.0:
        return big
    tiny = 1.0
    _, e = math.frexp(big)
    if e < -1023:  # subnormals: made normal first
        a, b, tiny = a / 2.2250738585072014e-308, b / 2.2250738585072014e-308, 2.2250738585072014e-308
        _, e = math.frexp(big / 2.2250738585072014e-308)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    for x in (a, b):
        x = x * scale
        t = x * _T27
        hi = t - (t - x)
        lo = x - hi
        x = hi * hi
        old = csum
        csum += x
        frac1 += (old - csum) + x
        x = 2.0 * hi * lo
        old = csum
        csum += x
        frac2 += (old - csum) + x
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _T27
    hi = t - (t - h)
    lo = h - hi
    x = -hi * hi
    old = csum
    csum += x
    frac1 += (old - csum) + x
    x = -2.0 * hi * lo
    old = csum
    csum += x
    frac2 += (old - csum) + x
    x = -lo * lo
    old = csum
    csum += x
    frac3 += (old - csum) + x
    x = csum - 1.0 + (frac1 + frac2 + frac3)
    return tiny * ((h + x / (2.0 * h)) / scale)


def lqr_pd(config: ControllerConfig, ctx) -> OnboardController:
    """The built-in onboard controller part (services.parts.OnboardController), built with the run's
    services.parts.Context; compiled where the run's kernels are (services/jit.py)."""
    controller = OnboardController(Helicopter(ctx.plant, ctx.plant_dt), ctx.dt, config, delay=ctx.actuation_delay)
    if jit.enabled():
        controller.compile()
    return controller
