"""Correlated uniforms, netem's `get_crandom` recurrence with its marginal put back to uniform.

netem computes x_n = (1 - rho) * U_n + rho * x_{n-1}. That makes neighbours correlated but squeezes x towards 0.5,
so with correlation a `loss 10% 25%` drops far fewer than 10 % of packets (a long-known netem quirk). We keep the
recurrence and return F(x_n), where F is the exact stationary CDF of x: F is increasing, so the dependence between
neighbours is netem's, and the marginal is uniform again, so every configured percentage is what you measure.
"""
from __future__ import annotations

import bisect
import functools
import math

import numpy as np

_GRID = 2048
_BELOW_ONE = math.nextafter(1.0, 0.0)


@functools.lru_cache(maxsize=64)
def stationary_cdf(rho: float) -> tuple[list[float], list[float]]:
    """(x, F(x)) on a grid of [0, 1] for x = sum_k (1 - rho) rho^k U_k, the stationary law of the recurrence.

    Built by convolving in one uniform term at a time: if X has CDF C then X + U[0, w] has CDF
    (I(x) - I(x - w)) / w with I the integral of C. Stops when the remaining terms fit in a fraction of a cell.
    """
    x = np.linspace(0.0, 1.0, _GRID + 1)
    h = 1.0 / _GRID
    cdf = np.clip(x / (1.0 - rho), 0.0, 1.0)
    w = (1.0 - rho) * rho
    remaining = rho
    while remaining > h / 8:
        # C is piecewise linear on the grid, so its integral is exact at the nodes (trapezoid) and quadratic between.
        integral = np.concatenate(([0.0], np.cumsum((cdf[1:] + cdf[:-1]) * (h / 2))))
        s = x - w
        j = np.clip(np.floor(s / h).astype(int), 0, _GRID - 1)
        d = s - x[j]
        slope = (cdf[j + 1] - cdf[j]) / h
        shifted = np.where(s > 0.0, integral[j] + cdf[j] * d + slope * d * d / 2, 0.0)
        cdf = (integral - shifted) / w
        remaining -= w
        w *= rho
    cdf = np.clip(cdf, 0.0, 1.0)
    cdf[-1] = 1.0
    return x.tolist(), cdf.tolist()


def _interp(v: float, xs: list[float], ys: list[float]) -> float:
    i = bisect.bisect_right(xs, v)
    if i <= 0:
        return ys[0]
    if i >= len(xs):
        return ys[-1]
    x0, x1 = xs[i - 1], xs[i]
    if x1 == x0:
        return ys[i]
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (v - x0) / (x1 - x0)


class CorrelatedUniform:
    """Feed it one fresh U[0, 1) per use; returns a U[0, 1) correlated with the previous output by `percent`."""

    def __init__(self, percent: float):
        self.rho = percent / 100.0
        self.last: float | None = None  # state x of the recurrence; None until first use
        if 0.0 < self.rho < 1.0:
            self._x, self._f = stationary_cdf(self.rho)

    def next(self, u: float) -> float:
        if self.rho == 0.0:
            return u
        if self.rho >= 1.0:
            # 100 %: every value equals the first one, as in netem.
            if self.last is None:
                self.last = u
            return self.last
        if self.last is None:
            # Start in the stationary law (netem starts at 0, which biases the first packets low).
            self.last = _interp(u, self._f, self._x)
        else:
            self.last = (1.0 - self.rho) * u + self.rho * self.last
        return min(_interp(self.last, self._x, self._f), _BELOW_ONE)
