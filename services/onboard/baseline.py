"""What the onboard baselines (lqi, dob) share with lqr-pd: the altitude and heading holds, and a cyclic law
u = trim + u_ff - K z - K_u (commands still in flight), saturated, that remembers what it sent.

Kept apart from services/onboard/controller.py so that the paper's controller stays as it is.
"""
from __future__ import annotations

import math

from .linear import Design


class Holds:
    """Altitude (z down) and heading on collective and pedal, as lqr-pd holds them: w' = b_col dcol,
    r' = b_ped dped, critically damped at the [onboard] natural frequencies alt_wn, yaw_wn (rad/s)."""

    def __init__(self, lin: Design, alt_wn: float, yaw_wn: float, trim_u, limits):
        b_col, b_ped = float(lin.B_full[5, 2]), float(lin.B_full[11, 3])
        self._kz, self._kvz = alt_wn * alt_wn / b_col, 2.0 * alt_wn / b_col
        self._kpsi, self._kr = yaw_wn * yaw_wn / b_ped, 2.0 * yaw_wn / b_ped
        self._trim = (trim_u[2], trim_u[3])
        self._limits = (limits[2], limits[3])

    def __call__(self, z: float, z_d: float, vD: float, psi: float, r: float) -> tuple[float, float]:
        col = self._trim[0] - self._kz * (z - z_d) - self._kvz * vD
        dpsi = (psi + math.pi) % (2.0 * math.pi) - math.pi
        ped = self._trim[1] - self._kpsi * dpsi - self._kr * r
        return clip(col, self._limits[0]), clip(ped, self._limits[1])


class Cyclic:
    """Lateral and longitudinal cyclic from an LQR gain K (2 x (n + 2 delay)) on the state z (n values) and the
    commands in flight (oldest first, as deviations from trim: the oldest is the one the plant flies now)."""

    def __init__(self, K, n: int, delay: int, trim_u, limits):
        self._K = [[float(v) for v in row[:n]] for row in K]
        self._Ku = [[float(v) for v in row[n:]] for row in K]
        self.in_flight = [0.0] * (2 * delay)
        self._trim = (float(trim_u[0]), float(trim_u[1]))
        self._limits = (limits[0], limits[1])
        self.applied = (0.0, 0.0)  # rad from trim: the command the plant flies over the coming tick
        self.saturated = False

    def __call__(self, z, ff=(0.0, 0.0)) -> tuple[float, float]:
        (k0, k1), (u0, u1), hist = self._K, self._Ku, self.in_flight
        lat = self._trim[0] + ff[0] - sum(k * e for k, e in zip(k0, z)) - sum(k * e for k, e in zip(u0, hist))
        lon = self._trim[1] + ff[1] - sum(k * e for k, e in zip(k1, z)) - sum(k * e for k, e in zip(u1, hist))
        out = (clip(lat, self._limits[0]), clip(lon, self._limits[1]))
        self.saturated = out != (lat, lon)
        sent = (out[0] - self._trim[0], out[1] - self._trim[1])
        if hist:
            self.applied = (hist[0], hist[1])
            del hist[:2]
            hist += sent
        else:
            self.applied = sent
        return out


def clip(value: float, limit: float) -> float:
    return -limit if value < -limit else limit if value > limit else value
