"""The onboard's state estimate when the sensors are real (sensors.py): a Kalman filter per world axis (N, E, D)
on [position (m), velocity (m/s), unmodelled acceleration (m/s^2)], fused from

- the IMU (attitude and rates, used as measured) and the commands applied, through the linear model's
  acceleration rows (services/onboard/linear.py: u', v' from theta, phi, q, p, u, v and the cyclic);
- the GPS position and velocity, late by `latency` ticks: the innovation is taken against the estimate stored
  for the fix's time and the correction is carried forward to now along the model (delayed-state update; exact
  for the linear filter's mean, the covariance is the current one's).

The third state takes the slow disturbance force and the model's error (a random walk, `pos_walk`).
Hand-written scalar maths: numpy's per-call cost dominates at this size. Pure: no clock, no I/O.
"""
from __future__ import annotations

import math
from collections import deque

from services.state import State

from .linear import LQR_STATES


class StateEstimator:
    """`tick(k, imu, applied)` gives the 12-state the controller flies on; `gps(k_fix, pos, vel)` fuses a fix
    measured at tick k_fix. imu = (phi, theta, psi, p, q, r) measured; applied = (lat, lon) acting now (rad)."""

    def __init__(self, design, dt: float, gps_std: float, gps_vel_std: float, pos_walk: float,
                 latency_ticks: int, accel_std: float = 0.05):
        self.dt = dt
        A, B = design.A, design.B
        self._Au = [float(v) for v in A[4]]
        self._Av = [float(v) for v in A[5]]
        self._Bu = [float(v) for v in B[4]]
        self._Bv = [float(v) for v in B[5]]
        ts = design.trim_state
        self._trim = [ts[i] for i in LQR_STATES]  # theta phi q p u v
        self._trim_u = (float(design.trim_controls[0]), float(design.trim_controls[1]))
        self._z0 = ts.z
        self._Rp = max(gps_std, 1e-3) ** 2
        self._Rv = max(gps_vel_std, 1e-3) ** 2
        self._qa = accel_std ** 2 * dt  # white acceleration noise, per tick
        self._qb = pos_walk ** 2 * dt  # random walk of the unmodelled acceleration, per tick
        # Per axis: x = [p, v, b], P (symmetric, 6 entries: pp pv pb vv vb bb).
        self.x = [[ts.x, 0.0, 0.0], [ts.y, 0.0, 0.0], [ts.z, 0.0, 0.0]]
        self.P = [[0.01, 0.0, 0.0, 0.01, 0.0, 0.25] for _ in range(3)]
        self._hist = deque(maxlen=latency_ticks + 2)  # (tick, copies of x) for the delayed update
        self._acc = (0.0, 0.0, 0.0)
        self._k = None

    def tick(self, k: int, imu, applied) -> tuple:
        phi, theta, psi, p, q, r = imu
        if self._k is not None:
            self._predict(k - self._k)
        self._k = k
        self._hist.append((k, [list(a) for a in self.x]))
        # Body velocity from the world estimate (R^T), then the model's body acceleration for the next step.
        cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), \
            math.sin(psi)
        vN, vE, vD = self.x[0][1], self.x[1][1], self.x[2][1]
        u = ct * cp * vN + ct * sp * vE - st * vD
        v = (sf * st * cp - cf * sp) * vN + (sf * st * sp + cf * cp) * vE + sf * ct * vD
        w = (cf * st * cp + sf * sp) * vN + (cf * st * sp - sf * cp) * vE + cf * ct * vD
        t = self._trim
        dx = (theta - t[0], phi - t[1], q - t[2], p - t[3], u - t[4], v - t[5])
        du = (applied[0] - self._trim_u[0], applied[1] - self._trim_u[1])
        au = sum(a * e for a, e in zip(self._Au, dx)) + self._Bu[0] * du[0] + self._Bu[1] * du[1]
        av = sum(a * e for a, e in zip(self._Av, dx)) + self._Bv[0] * du[0] + self._Bv[1] * du[1]
        self._acc = (cp * au - sp * av, sp * au + cp * av, 0.0)
        x = self.x
        return State(x[0][0], x[1][0], x[2][0], u, v, w, phi, theta, psi, p, q, r)

    def _predict(self, n: int) -> None:
        h = self.dt
        for _ in range(n):
            for i in range(3):
                xp, xv, xb = self.x[i]
                a = self._acc[i] + xb
                self.x[i] = [xp + xv * h + 0.5 * a * h * h, xv + a * h, xb]
                pp, pv, pb, vv, vb, bb = self.P[i]
                h2 = 0.5 * h * h
                # F = [[1, h, h2], [0, 1, h], [0, 0, 1]]; P <- F P F' + Q
                npp = pp + 2 * h * pv + 2 * h2 * pb + h * h * vv + 2 * h * h2 * vb + h2 * h2 * bb
                npv = pv + h * pb + h * vv + (h * h + h2) * vb + h * h2 * bb
                npb = pb + h * vb + h2 * bb
                nvv = vv + 2 * h * vb + h * h * bb + self._qa
                nvb = vb + h * bb
                nbb = bb + self._qb
                self.P[i] = [npp, npv, npb, nvv, nvb, nbb]

    def gps(self, k_fix: int, pos, vel) -> None:
        """Fuse a fix measured at tick k_fix (position m, velocity m/s, world frame)."""
        past = None
        for kk, xs in self._hist:
            if kk == k_fix:
                past = xs
                break
        if past is None:
            past = [list(a) for a in self.x]
            k_fix = self._k
        n = self._k - k_fix
        for i in range(3):
            d = self._update_axis(i, past[i], pos[i], vel[i])
            # carry the correction forward along the model: Phi^j = [[1, jh, (jh)^2/2], [0, 1, jh], [0, 0, 1]]
            for kk, xs in self._hist:
                if kk >= k_fix:
                    _add(xs[i], d, (kk - k_fix) * self.dt)
            _add(self.x[i], d, n * self.dt)

    def _update_axis(self, i: int, xh, zp: float, zv: float) -> list:
        pp, pv, pb, vv, vb, bb = self.P[i]
        # position
        s = pp + self._Rp
        k0, k1, k2 = pp / s, pv / s, pb / s
        y = zp - xh[0]
        d = [k0 * y, k1 * y, k2 * y]
        pp, pv, pb, vv, vb, bb = (pp - k0 * pp, pv - k0 * pv, pb - k0 * pb, vv - k1 * pv, vb - k1 * pb,
                                  bb - k2 * pb)
        # velocity
        s = vv + self._Rv
        k0, k1, k2 = pv / s, vv / s, vb / s
        y = zv - (xh[1] + d[1])
        d = [d[0] + k0 * y, d[1] + k1 * y, d[2] + k2 * y]
        self.P[i] = [pp - k0 * pv, pv - k0 * vv, pb - k0 * vb, vv - k1 * vv, vb - k1 * vb, bb - k2 * vb]
        return d


def _add(x, d, tau: float) -> None:
    x[0] += d[0] + d[1] * tau + 0.5 * d[2] * tau * tau
    x[1] += d[1] + d[2] * tau
    x[2] += d[2]
