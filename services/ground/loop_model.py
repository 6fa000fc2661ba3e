"""The onboard closed loop as the ground's model of it: from the compensation C_N (m) and its rate (m/s) that the
onboard applies to the horizontal position and velocity it produces (linear, at hover).

Built from the project's own linear design (services/onboard/linear.py: eq. 10's A, B, the discrete LQR K with the
actuation delay) and the position P loop of services/onboard/controller.py, v_ref = C_N_dot + kp (C_N - p), at the
control rate. It is what the delay-aware RCT (rct_da.py) uses to rebuild, from the compensation actually flown,
the error the helicopter would have had without it (modified filtered-x LMS, Smith predictor in the learning law).
Superposition holds because the loop is linear; the path's own response is left in the measured error.
"""
from __future__ import annotations

import numpy as np

from services import diskcache, jit


class LoopModel:
    """Discrete closed loop at dt: state z = [theta phi q p u v, commands in flight, p_x, p_y]; input
    w = [C_x, C_y, C_dot_x, C_dot_y]; `advance(w)` moves one control tick, `position` / `velocity` read it."""

    def __init__(self, design, kp: float):
        A, B, K, d, dt = design.A, design.B, np.asarray(design.K), design.delay, design.dt
        n, m = 6, 2
        # Continuous plant with the two position integrators (hover, heading north: p_dot = [u, v]).
        Ac = np.zeros((n + 2, n + 2))
        Ac[:n, :n] = A
        Ac[n, 4] = 1.0
        Ac[n + 1, 5] = 1.0
        Bc = np.zeros((n + 2, m))
        Bc[:n] = B
        M = np.zeros((n + 2 + m, n + 2 + m))
        M[:n + 2, :n + 2], M[:n + 2, n + 2:] = Ac * dt, Bc * dt
        E = diskcache.array("expm", lambda: _expm(M), (M,), code=(__file__,))  # no scipy import at start-up
        Ad, Bd = E[:n + 2, :n + 2], E[:n + 2, n + 2:]
        # A world-frame acceleration (north, east) on u', v', held over a tick: the loop's compliance to a force
        # (its own exponential, so that Ad and Bd stay bit for bit what rct-da has always flown).
        F = np.zeros((n + 2 + m, n + 2 + m))
        F[:n + 2, :n + 2] = Ac * dt
        F[4, n + 2], F[5, n + 3] = dt, dt
        Bf = diskcache.array("expm", lambda: _expm(F), (F,), code=(__file__,))[:n + 2, n + 2:]
        # z = [x6, p2, u_{k-d} .. u_{k-1}]; the oldest command in flight is the one applied.
        N = n + 2 + m * d
        self._N = N
        Az = np.zeros((N, N))
        Az[:n + 2, :n + 2] = Ad
        Bu = np.zeros((N, m))  # where this tick's command enters
        if d == 0:
            Bu[:n + 2] = Bd
        else:
            Az[:n + 2, n + 2:n + 2 + m] = Bd
            for i in range(d - 1):
                Az[n + 2 + m * i:n + 2 + m * (i + 1), n + 2 + m * (i + 1):n + 2 + m * (i + 2)] = np.eye(m)
            Bu[n + 2 + m * (d - 1):] = np.eye(m)
        # Controller: u = -K [x6 - (0,0,0,0, v_ref), hist], v_ref = C_dot + kp (C - p).
        Kx, Kh = K[:, :n], K[:, n:]
        Fz = np.zeros((m, N))  # u = Fz z + Fw w
        Fz[:, :n] = -Kx
        Fz[:, n:n + 2] = -kp * Kx[:, 4:6]  # u = -Kx x6 + K_v v_ref - Kh hist, v_ref = C_dot + kp (C - p)
        Fz[:, n + 2:] = -Kh
        Fw = np.zeros((m, 4))
        Fw[:, 0:2] = kp * Kx[:, 4:6]
        Fw[:, 2:4] = Kx[:, 4:6]
        self.Phi = Az + Bu @ Fz
        self.Gam = Bu @ Fw
        self._force = np.zeros((N, m))
        self._force[:n + 2] = Bf
        self.z = np.zeros(N)
        self.dt = dt
        # Compiled (services/jit.py): the two products as loops, summed in another order than BLAS (last bits).
        self._advance = jit.compiled(advance_into) if jit.enabled() else None
        if self._advance is not None:
            self._advance(self.Phi, self.z, self.Gam, np.zeros(4), np.empty(N))  # loaded here, not in the loop

    def reset(self) -> None:
        self.z[:] = 0.0

    def advance(self, w) -> None:
        if self._advance is not None:
            z = np.empty(self._N)
            self._advance(self.Phi, self.z, self.Gam, np.asarray(w, dtype=float), z)
            self.z = z
            return
        self.z = self.Phi @ self.z + self.Gam @ np.asarray(w, dtype=float)

    def behind(self, x: float, y: float, vx: float, vy: float) -> np.ndarray:
        """[x, y, vx, vy] less the model's position and velocity (m, m/s), without the copies of both."""
        z = self.z
        return np.array([x - z[6], y - z[7], vx - z[4], vy - z[5]])

    @property
    def position(self) -> np.ndarray:
        return self.z[6:8].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.z[4:6].copy()

    def response(self, w: float) -> complex:
        """The loop's gain from C_N to position at w (rad/s), C_N flown with its rate (C_dot = i w C_N)."""
        z = np.exp(1j * w * self.dt)
        x = np.linalg.solve(z * np.eye(self._N) - self.Phi, self.Gam[:, [0, 2]] @ np.array([1.0, 1j * w]))
        return complex(x[6])

    def force_response(self, w: float) -> complex:
        """The loop's gain from a north acceleration (m/s^2) to north position (m) at w (rad/s): its compliance."""
        z = np.exp(1j * w * self.dt)
        return complex(np.linalg.solve(z * np.eye(self._N) - self.Phi, self._force[:, 0])[6])

    def stable(self) -> bool:
        return bool(np.max(np.abs(np.linalg.eigvals(self.Phi))) < 1.0)


def advance_into(Phi, z, Gam, w, out):
    """out = Phi z + Gam w, row by row (numba; LoopModel.advance)."""
    for i in range(z.shape[0]):
        a = 0.0
        for j in range(z.shape[0]):
            a += Phi[i, j] * z[j]
        b = 0.0
        for j in range(w.shape[0]):
            b += Gam[i, j] * w[j]
        out[i] = a + b


def _expm(M):
    from scipy.linalg import expm

    return expm(M)
