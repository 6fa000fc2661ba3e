"""The plant's RK4 step compiled by numba (services/jit.py): the same `model.deriv`, the same order of operations,
no fastmath, so it gives the same bits as model.Helicopter.step (tests/test_kernels.py)."""
from __future__ import annotations

import functools
import math

import numpy as np

from services import jit

from . import disturbance, model, wind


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


def tick_into(s, p, n, h, k, lat, lon, col, ped, t0, rows, at, t):
    """One control tick in place on s: the controls saturated as Helicopter.saturate does, then n RK4 steps of h
    from t0, each with the built-in vibration or wind field (their compiled_form) sampled at its start as the
    Python plant samples it. p: the four control limits, then the compiled form. Row `at` of `rows`
    (reports.PLANT_COLUMNS) gets the time t, the state before the tick and the command as given. False (s and rows
    untouched) for a non-finite control: the caller raises Helicopter.saturate's error."""
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(col) and math.isfinite(ped)):
        return False
    row = rows[at]
    row[0] = t
    for j in range(12):
        row[1 + j] = s[j]
    row[13], row[14], row[15], row[16] = lat, lon, col, ped
    c = np.empty(4)
    i = 0
    for value in (lat, lon, col, ped):
        limit = p[i]
        c[i] = -limit if value < -limit else limit if value > limit else value
        i += 1
    form = p[4]  # 0: none, 1: the vibration (Disturbance.compiled_form), 2: the wind field (WindField's)
    for i in range(n):
        t = t0 + i * h
        d0, d1 = 0.0, 0.0
        if form == 1.0:
            _, d0, d1 = disturbance.vibration_at(t, p[5], p[6], p[7], p[8], p[9], p[10])
        elif form == 2.0:
            d0, d1 = wind.field_at(s[0], s[1], p, 5)
        rk4_into(s, c, d0, d1, 0.0, k, h, s)
    return True


def world_velocities_into(states, out):
    """model.world_velocity of each row of states (n, >= 9) into out (n, 3)."""
    for i in range(states.shape[0]):
        r = states[i]
        state = (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8])
        out[i, 0], out[i, 1], out[i, 2] = model.world_velocity(state)


def world_velocities(states) -> np.ndarray:
    """The world-frame velocity (m/s) of each state, compiled: the same bits as model.world_velocity."""
    out = np.empty((len(states), 3))
    jit.compiled(world_velocities_into, uses=(model.world_velocity,))(np.ascontiguousarray(states), out)
    return out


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
        self.tick = None  # the whole tick compiled, for the built-in vibration (`fuse`)
        # The first call loads the kernel from numba's cache (or compiles it): here, not in the flight's loop.
        self.rk4(self.s.copy(), self.c, 0.0, 0.0, 0.0, self.k, self.h, np.empty(12))

    def fuse(self, limits, form, n: int) -> None:
        """Fly each tick of n plant steps as one call, `tick(lat, lon, col, ped, t0, rows, i, t)` (tick_into on s),
        with these control limits and Disturbance.compiled_form."""
        self.p = np.array((*limits, *form), dtype=float)
        kernel = jit.compiled(tick_into, uses=(model.deriv, disturbance.vibration_at, wind.field_at, rk4_into))
        self.scratch = np.empty((1, 17))  # the row of a tick that no one records
        kernel(self.s.copy(), self.p, 1, self.h, self.k, 0.0, 0.0, 0.0, 0.0, 0.0, self.scratch, 0, 0.0)  # loaded
        self.tick = functools.partial(jit.entry(kernel), self.s, self.p, n, self.h, self.k)

    def set_controls(self, controls) -> None:
        self.c[:] = controls

    def step(self, dist) -> None:
        d0, d1, d2 = dist
        self.rk4(self.s, self.c, d0, d1, d2, self.k, self.h, self.s)
