"""The plant's RK4 step compiled by numba (services/jit.py): the same `model.deriv`, the same order of operations,
no fastmath, so it gives the same bits as model.Helicopter.step (tests/test_kernels.py)."""
from __future__ import annotations

import numpy as np

from services import jit

from . import model


def rk4_into(s, c, d0, d1, d2, k, h, out):
    """One RK4 step of h s from state s (array of 12) with controls c and disturbance (d0, d1, d2) held, into
    out (which may be s): Helicopter.step's arithmetic, element by element."""
    d = (d0, d1, d2)
    h2 = 0.5 * h
    h6 = h / 6.0
    y = np.empty(12)
    k1 = model.deriv(s, c, d, k)
    for i in range(12):
        y[i] = s[i] + h2 * k1[i]
    k2 = model.deriv(y, c, d, k)
    for i in range(12):
        y[i] = s[i] + h2 * k2[i]
    k3 = model.deriv(y, c, d, k)
    for i in range(12):
        y[i] = s[i] + h * k3[i]
    k4 = model.deriv(y, c, d, k)
    for i in range(12):
        out[i] = s[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


class Stepper:
    """One plant step at a time on a state held in an array: `step(dist)` with the controls of `set_controls`
    (already saturated, rad) and the world disturbance acceleration (m/s^2) held over the step."""

    def __init__(self, heli: model.Helicopter, state):
        self.k = np.array(heli.constants)
        self.h = heli.dt
        self.s = np.array(state, dtype=float)
        self.last = None  # the State last made from s
        self.c = np.zeros(4)
        self.rk4 = jit.compiled(rk4_into, uses=(model.deriv,))

    def set_controls(self, controls) -> None:
        self.c[:] = controls

    def step(self, dist) -> None:
        d0, d1, d2 = dist
        self.rk4(self.s, self.c, d0, d1, d2, self.k, self.h, self.s)
