"""The link's delays and the two hosts' clocks, estimated on line by a Kalman filter from message stamps (the
paper's future work: "time delay should be estimated by the optimal filters").

Each fix that reaches the ground closes an NTP exchange (Mills, IEEE Trans. Commun. 1991): the last path message
to reach the helicopter before the fix was sent at T1 (ground clock) and arrived at T2 (helicopter clock); the fix
was sent at T3 (helicopter) and arrived at T4 (ground). With theta the ground's clock minus the helicopter's,

    a = T2 - T1 = d_down - theta,        b = T4 - T3 = d_up + theta.

State x = [theta (s), rho (drift, s/s), m (mean one-way delay, s), delta (half the asymmetry, s)], so that
d_up = m + delta, d_down = m - delta; theta follows the drift, theta' = rho (Giorgi & Narduzzi, IEEE TIM 2011).
From one direction alone a one-way delay is not observable, and from both only theta + delta is: the filter
splits them by its priors, delta ~ N(0, asym_std^2) (NTP's symmetric-path assumption) and theta wide. With a
common clock (`common_clock`), theta = rho = 0 is known and the two delays are separate. The measurement noise
of each direction is its jitter, estimated from the innovations (gain 1/16, as RFC 3550's jitter).
Times in ns in, seconds out. Pure: no clock, no I/O.
"""
from __future__ import annotations

import math

import numpy as np

from services import jit

H_DOWN = np.array([-1.0, 0.0, 1.0, -1.0])
H_UP = np.array([1.0, 0.0, 1.0, 1.0])
JITTER_GAIN = 1.0 / 16.0
GATE = 6.0  # innovations beyond this many sigma are down-weighted (pareto tails, reordering)


class DelayEstimator:
    def __init__(self, common_clock: bool = False, asym_std: float = 0.01, jitter_init: float = 0.05,
                 delay_walk: float = 1e-3):
        """delay_walk (s/sqrt(s)): how fast the mean delays may wander; jitter_init (s): first guess of jitter."""
        self.common_clock = common_clock
        self.x = np.zeros(4)
        if common_clock:
            self.P = np.diag([1e-18, 1e-24, 100.0, 100.0])
        else:
            self.P = np.diag([100.0, 1e-6, 100.0, asym_std ** 2])
        self._q = np.array([0.0 if common_clock else 1e-10, 0.0 if common_clock else 1e-16, delay_walk ** 2,
                            delay_walk ** 2 * 0.01])
        self._var = {"up": jitter_init ** 2, "down": jitter_init ** 2}
        self._t = None  # helicopter-clock time (s) of the state
        self._last_down = -1
        self._seen_up: set[int] = set()
        self.samples = 0
        # Compiled (services/jit.py): predict and update as loops on x and P in place, summed in another order
        # than BLAS's products (last bits); the plain path is the numpy one below.
        self._kernels = None
        if jit.enabled():
            self._kernels = jit.compiled(predict_into), jit.compiled(update_into)
            self._FP, self._PH = np.empty((4, 4)), np.empty(4)  # the kernels' scratch, written before it is read
            x, P = self.x.copy(), self.P.copy()  # loaded here, not in the flight's loop
            self._kernels[0](x, P, self._q, 1.0, self._FP)
            self._kernels[1](x, P, H_UP, 0.0, 1.0, 0, GATE, JITTER_GAIN, self._PH)

    # ---------------------------------------------------------------- measurements

    def on_fix(self, fix, t4_ns: int) -> None:
        """A fix that arrived at the ground at t4_ns (ground clock): one up sample, and one down sample when it
        echoes a path message not used before."""
        if fix.seq in self._seen_up:
            return  # a duplicate copy: the same measurement again
        if len(self._seen_up) > 4096:
            self._seen_up.clear()
        self._seen_up.add(fix.seq)
        if fix.rx_ref_stamp_ns >= 0 and fix.rx_ref_ns >= 0 and fix.rx_ref_stamp_ns != self._last_down:
            self._last_down = fix.rx_ref_stamp_ns
            self._update("down", H_DOWN, (fix.rx_ref_ns - fix.rx_ref_stamp_ns) * 1e-9, fix.rx_ref_ns * 1e-9)
        self._update("up", H_UP, (t4_ns - fix.stamp_ns) * 1e-9, fix.stamp_ns * 1e-9)

    def _update(self, direction: str, H, z: float, t: float) -> None:
        self._predict(t)
        if self._kernels is not None:
            self._var[direction] = self._kernels[1](self.x, self.P, H, z, self._var[direction], self.samples, GATE,
                                                    JITTER_GAIN, self._PH)
            self.samples += 1
            return
        x, P = self.x, self.P
        PH = P @ H
        hph = float(H @ PH)
        innov = z - float(H @ x)
        var = self._var[direction]
        if self.samples > 20 and innov * innov > GATE * GATE * (var + hph):
            var = innov * innov / (GATE * GATE)  # an outlier: weigh it as such, do not let it set the jitter
        else:
            self._var[direction] += JITTER_GAIN * (max(innov * innov - hph, 0.0) - self._var[direction])
        S = hph + max(var, 1e-12)
        K = PH / S
        self.x = x + K * innov
        self.P = P - K[:, None] * PH  # np.outer's products, without its wrapper
        self.P = 0.5 * (self.P + self.P.T)
        self.samples += 1

    def _predict(self, t: float) -> None:
        if self._t is None:
            self._t = t
            return
        dt = t - self._t
        if dt <= 0:
            return  # out of order: use it at the state's time
        self._t = t
        self.x[0] += self.x[1] * dt
        if self._kernels is not None:
            self._kernels[0](self.x, self.P, self._q, dt, self._FP)
            return
        F = np.eye(4)
        F[0, 1] = dt
        self.P = F @ self.P @ F.T + np.diag(self._q * dt)

    # ---------------------------------------------------------------- estimates

    def state(self) -> dict:
        """What a respawned ground needs to resume the estimate (plain numbers and lists; the checkpoint)."""
        return {"x": self.x.tolist(), "P": self.P.tolist(), "var": dict(self._var), "t": self._t,
                "last_down": self._last_down, "samples": self.samples}

    def load_state(self, state: dict) -> None:
        """Resume from state(); ValueError (what is wrong) unless it is shaped as this estimator's and finite. The
        duplicate filter starts empty: a copy of a fix from before the respawn is taken again, once."""
        try:
            x, P = np.asarray(state["x"], float), np.asarray(state["P"], float)
            var = {d: float(state["var"][d]) for d in ("up", "down")}
            t, last, n = state["t"], int(state["last_down"]), int(state["samples"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"delay estimate: {exc!r}") from None
        if x.shape != (4,) or P.shape != (4, 4) or not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise ValueError("delay estimate: x, P not 4 and 4x4 finite numbers")
        if not all(math.isfinite(v) and v >= 0 for v in var.values()) or n < 0 or (
                t is not None and not (isinstance(t, (int, float)) and math.isfinite(t))):
            raise ValueError("delay estimate: jitter, time or samples out of range")
        self.x, self.P, self._var, self._t, self._last_down, self.samples = x, P, var, t, last, n

    @property
    def ready(self) -> bool:
        return self.samples >= 4

    @property
    def exchanged(self) -> bool:
        """A fix has echoed a path message: both directions measured, so the offset is more than its prior."""
        return self._last_down >= 0

    @property
    def offset(self) -> float:
        return float(self.x[0])

    def direction(self, name: str) -> tuple[float, float, float]:
        """(mean delay, its 1-sigma uncertainty, jitter std), s."""
        s = 1.0 if name == "up" else -1.0
        mean = float(self.x[2] + s * self.x[3])
        P = self.P
        var = P[2, 2] + P[3, 3] + 2 * s * P[2, 3]
        return mean, math.sqrt(max(var, 0.0)), math.sqrt(self._var[name])

    def heli_time(self, ground_ns: int) -> float:
        """The helicopter's time (s) at which the ground's clock reads ground_ns, by the estimate."""
        tg = ground_ns * 1e-9
        if self._t is None:
            return tg
        th, rho = float(self.x[0]), float(self.x[1])  # theta at self._t, drift
        return (tg - th + rho * self._t) / (1.0 + rho)

    def summary(self) -> dict:
        up, down = self.direction("up"), self.direction("down")
        return {"offset_s": self.offset, "offset_std_s": math.sqrt(max(self.P[0, 0], 0.0)),
                "drift_ppm": float(self.x[1]) * 1e6, "drift_std_ppm": math.sqrt(max(self.P[1, 1], 0.0)) * 1e6,
                "up_delay_s": up[0], "up_delay_std_s": up[1], "up_jitter_s": up[2],
                "down_delay_s": down[0], "down_delay_std_s": down[1], "down_jitter_s": down[2],
                "samples": self.samples}


def predict_into(x, P, q, dt, FP):
    """P = F P F^T + diag(q dt), F = I + dt e_0 e_1^T, in place (numba; DelayEstimator._predict, whose x it
    leaves alone). FP: scratch 4 x 4."""
    for i in range(4):
        for j in range(4):
            FP[i, j] = P[i, j] + dt * P[1, j] if i == 0 else P[i, j]
    for i in range(4):
        for j in range(4):
            P[i, j] = FP[i, j] + dt * FP[i, 1] if j == 0 else FP[i, j]
        P[i, i] += q[i] * dt


def update_into(x, P, H, z, var_dir, samples, gate, gain, PH):
    """DelayEstimator._update's measurement step in place on x and P (numba): returns the direction's jitter
    variance after it. PH: scratch 4."""
    hph = 0.0
    hx = 0.0
    for i in range(4):
        a = 0.0
        for j in range(4):
            a += P[i, j] * H[j]
        PH[i] = a
    for i in range(4):
        hph += H[i] * PH[i]
        hx += H[i] * x[i]
    innov = z - hx
    var = var_dir
    if samples > 20 and innov * innov > gate * gate * (var + hph):
        var = innov * innov / (gate * gate)  # an outlier: weigh it as such, do not let it set the jitter
    else:
        var_dir += gain * (max(innov * innov - hph, 0.0) - var_dir)
    S = hph + max(var, 1e-12)
    for i in range(4):
        k = PH[i] / S
        x[i] += k * innov
        for j in range(4):
            P[i, j] -= k * PH[j]
    for i in range(4):
        for j in range(i + 1, 4):
            P[i, j] = P[j, i] = 0.5 * (P[i, j] + P[j, i])
    return var_dir
