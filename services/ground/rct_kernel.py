"""RCT's forward pass and analytic update (services/ground/rct.py) as loops for numba (services/jit.py), on the
weights' own memory.

At nets this small (2 x 10 hidden units) torch's per-operation overhead was most of a step; these loops do the
same arithmetic in a fixed order, compiled without fastmath. The sums run in another order than torch's bmm, so
the results differ from the torch version in the last bits (docs/performance.md measures by how much;
tests/test_kernels.py bounds it).
"""
from __future__ import annotations

import math

import numpy as np

from services import jit

TANH, SIGMOID, RELU = 0, 1, 2
ACT_CODES = {"tanh": TANH, "sigmoid": SIGMOID, "relu": RELU}


def forward(theta, X2, I, O, H, act, h, d1, s, Y):
    """theta (N, P) weights, X2 (N, I+1, 2) = [input, its rate]. Writes the hidden activations h, σ'(z) d1 and
    ż s (N, H) and Y (N, O, 2) = [C_N, Ċ_N]."""
    N = theta.shape[0]
    nA = H * (I + 1)
    for n in range(N):
        for j in range(H):
            z = 0.0
            zd = 0.0
            for i in range(I + 1):
                a = theta[n, j * (I + 1) + i]
                z += a * X2[n, i, 0]
                zd += a * X2[n, i, 1]
            if act == TANH:
                hj = math.tanh(z)
                dj = 1.0 - hj * hj
            elif act == SIGMOID:
                hj = 1.0 / (1.0 + math.exp(-z))
                dj = hj - hj * hj
            else:
                hj = z if z > 0.0 else 0.0
                dj = 1.0 if z > 0.0 else 0.0
            h[n, j], d1[n, j], s[n, j] = hj, dj, zd
        for o in range(O):
            base = nA + o * (H + 1)
            y = 0.0
            yd = 0.0
            for j in range(H):
                w = theta[n, base + j]
                y += w * h[n, j]
                yd += w * (d1[n, j] * s[n, j])
            Y[n, o, 0] = y + theta[n, base + H]
            Y[n, o, 1] = yd


def update(theta, X2, I, O, H, act, h, d1, s, Y, v, kp, kd, lr, eps, normalised, max_output, J):
    """One gradient step of E = ½ v² on g = kp C_N + kd Ċ_N (eq. 21), NLMS-normalised per net if asked; v (N*O,)
    the training signal, zeroed per output where the output sits at its clamp and v pushes it further out.
    J (O, P) is scratch. Returns False if a weight became non-finite."""
    N, P = theta.shape
    nA = H * (I + 1)
    for n in range(N):
        J[:, :] = 0.0
        for o in range(O):
            base = nA + o * (H + 1)
            for j in range(H):
                hj, dj, sj = h[n, j], d1[n, j], s[n, j]
                if act == TANH:  # σ'' = −2 h σ'
                    k0 = (hj * sj * (-2.0 * kd) + kp) * dj
                elif act == SIGMOID:  # σ'' = (1 − 2h) σ'
                    k0 = ((hj * -2.0 + 1.0) * sj * kd + kp) * dj
                else:
                    k0 = dj * kp
                k1 = dj * kd
                w2 = theta[n, base + j]
                for i in range(I + 1):
                    J[o, j * (I + 1) + i] = w2 * (k0 * X2[n, i, 0] + k1 * X2[n, i, 1])
                J[o, base + j] = hj * kp + (dj * sj) * kd
            J[o, base + H] = kp
        for o in range(O):
            vo = v[n * O + o]
            y = Y[n, o, 0]
            if abs(y) >= max_output and vo * y > 0.0:
                vo = 0.0
            scale = lr
            if normalised:
                sq = 0.0
                for oo in range(O):
                    for p in range(P):
                        sq += J[oo, p] * J[oo, p]
                scale = lr / (eps + sq)
            vo = vo * scale
            for p in range(P):
                theta[n, p] += vo * J[o, p]
    total = 0.0
    for n in range(N):
        for p in range(P):
            total += theta[n, p]
    return math.isfinite(total)


class Kernel:
    """The compiled step of one RCT (its weights `theta`, (N, P), updated in place; dims (N, I, O, H); config an
    RCTConfig), with its scratch arrays."""

    def __init__(self, theta: np.ndarray, dims, config):
        N, I, O, H = dims
        self.theta, self.dims, self.c = theta, dims, config
        self.act = ACT_CODES[config.activation]
        self.h, self.d1, self.s = np.zeros((N, H)), np.zeros((N, H)), np.zeros((N, H))
        self.Y = np.zeros((N, O, 2))
        self.J = np.zeros((O, theta.shape[1]))
        self._forward = jit.compiled(forward)
        self._update = jit.compiled(update)
        # The first calls load the kernels from numba's cache (or compile them): here, not in the flight's loop.
        scratch = Kernel.__new__(Kernel)
        scratch.__dict__.update(self.__dict__, theta=theta.copy(), h=self.h.copy(), d1=self.d1.copy(),
                                s=self.s.copy(), Y=self.Y.copy(), J=self.J.copy())
        scratch.step(np.zeros((N, I + 1, 2)), np.zeros(2), True)

    def forward(self, X2):
        """Y (N, O, 2) = [C_N, Ċ_N] for X2 (N, I+1, 2), in a buffer the next call reuses."""
        _, I, O, H = self.dims
        self._forward(self.theta, X2, I, O, H, self.act, self.h, self.d1, self.s, self.Y)
        return self.Y

    def step(self, X2, v, learn: bool):
        """Forward, and if `learn` one update from training signal v and forward again: (Y, weights finite)."""
        Y = self.forward(X2)
        if not learn:
            return Y, True
        _, I, O, H = self.dims
        c = self.c
        finite = self._update(self.theta, X2, I, O, H, self.act, self.h, self.d1, self.s, Y, v, c.kp, c.kd, c.lr,
                              c.eps, c.normalised, c.max_output, self.J)
        return self.forward(X2), finite
