"""Options of the iterative learning control, `[ilc]`, and its convergence condition (torch-free: reading options
does not import torch). Its delay estimator, preview and network are rct-da's (`[rct_da]`, `[rct]`).

The learning law, per pass over the same place, is K_{j+1} = Q (K_j + L e_j) with L = gain x a time lead: the
lap-to-lap error then falls monotonically when max over the lap's frequencies of |Q (1 - L G)| < 1, G the loop
model's gain from C_N to position (services/ground/loop_model.py). `condition` computes it; `check` refuses at
start a gain beyond it, naming the option and the margin (docs/ilc.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from services.plant.params import check_numbers

LEAD_MAX_S = 2.0  # the longest lead the automatic choice tries


_NON_NEGATIVE = ("q_sigma", "blend_s", "settle_s", "diverge_floor", "residual_share", "k_after")


@dataclass(frozen=True)
class ILCConfig:
    """gain: the learning gain (each pass adds gain x the error, led by `lead`, to the learnt compensation).
    lead (s): the learning's time lead; -1 = chosen from the loop model (the one that minimises the condition).
    q_sigma (s): width of the zero-phase Gaussian Q-filter over the path (0 = none): what is faster is not learnt.
    map_gain: how much of each new pass the map of the rebuilt disturbance takes (the first pass: all of it).
    blend_s (s): the map enters the output (and leaves the network's target) over this time, so the two do not
        both compensate while the network lets go.
    k_after: K learns from this many passes after the map is in (the network lets go of what repeats meanwhile,
        and an error that changes for that reason is not K's to learn).
    diverge_ratio, diverge_floor (m): a pass whose rms error is more than ratio x the previous pass's and above
        the floor is divergence; on_diverge then "stop"s the learning (the map is kept) or "leak"s it (halved
        every pass from then on).
    cell (m): the grid of the map over position, for a path without a period (a waypoint mission).
    settle_s (s): nothing is learnt for this long from the start, and after a respawn for a lap or this long if
        longer (the loop model settles on the fixes; the outage's error does not repeat).
    residual_share: once the map is in, what it leaves (what does not repeat) is low-passed over residual_share x
        the horizon (the round trip and the playout delay) before rct-da's network predicts it (0 = not).
    max_output (m): clamp on the whole compensation sent (network + map + learnt correction).
    """

    gain: float = 0.3
    lead: float = -1.0
    q_sigma: float = 1.0
    map_gain: float = 0.5
    blend_s: float = 5.0
    k_after: float = 2.0
    diverge_ratio: float = 1.5
    diverge_floor: float = 0.005
    on_diverge: str = "leak"
    cell: float = 0.05
    settle_s: float = 1.0
    residual_share: float = 1.0
    max_output: float = 1.0

    def __post_init__(self):
        if self.on_diverge not in ("stop", "leak"):
            raise ValueError(f"on_diverge must be stop or leak, got {self.on_diverge!r}")
        check_numbers(self, skip=("on_diverge",))
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "lead":
                ok, need = v >= 0 or v == -1, ">= 0 s or -1 (chosen from the loop model)"
            elif f.name in _NON_NEGATIVE:
                ok, need = v >= 0, ">= 0"
            else:
                ok, need = f.name == "on_diverge" or v > 0, "> 0"
            if not ok:
                raise ValueError(f"{f.name} must be {need}, got {v!r}")
        if self.k_after > 100:
            raise ValueError(f"k_after must be <= 100 passes, got {self.k_after!r}")
        if self.map_gain > 1:
            raise ValueError(f"map_gain must be <= 1, got {self.map_gain!r}")
        if self.diverge_ratio <= 1:
            raise ValueError(f"diverge_ratio must be > 1, got {self.diverge_ratio!r}")


def kernel(q_sigma: float, bin_s: float) -> np.ndarray:
    """The Q-filter's taps over bins of bin_s s (odd length, sum 1): a Gaussian of width q_sigma s to 3 sigma."""
    half = int(math.ceil(3.0 * q_sigma / bin_s)) if q_sigma > 0 else 0
    k = np.arange(-half, half + 1) * bin_s
    q = np.exp(-0.5 * (k / q_sigma) ** 2) if q_sigma > 0 else np.ones(1)
    return q / q.sum()


def condition(model, gain: float, lead_s: float, q: np.ndarray, bin_s: float, period: float, _g=None) -> float:
    """max over the pass's frequencies (2 pi k / period up to the bins' Nyquist) of |Q (1 - L G)|, L = gain
    e^{i w lead}: below 1, the error per pass falls monotonically (frequency-domain ILC condition)."""
    w = 2 * np.pi * np.arange(int(period / (2 * bin_s)) + 1) / period
    g = np.array([model.response(x) for x in w]) if _g is None else _g
    half = (len(q) - 1) // 2
    qw = np.cos(np.outer(w, np.arange(-half, half + 1) * bin_s)) @ q  # zero phase: real
    return float(np.max(np.abs(qw * (1.0 - gain * np.exp(1j * w * lead_s) * g))))


def design_law(config: ILCConfig, model, bin_s: float, period: float) -> tuple[float, float, np.ndarray]:
    """(lead s, condition, Q taps) for the options: the given lead, or the one in 0..LEAD_MAX_S (in bins) that
    minimises the condition."""
    q = kernel(config.q_sigma, bin_s)
    if config.lead >= 0:
        leads = [round(config.lead / bin_s) * bin_s]
    else:
        leads = [i * bin_s for i in range(int(LEAD_MAX_S / bin_s) + 1)]
    w = 2 * np.pi * np.arange(int(period / (2 * bin_s)) + 1) / period
    g = np.array([model.response(x) for x in w])
    best = min((condition(model, config.gain, lead, q, bin_s, period, g), lead) for lead in leads)
    return best[1], best[0], q


def period_of(path) -> float | None:
    """The period (s) a path declares (`period`, a positive number), else None: a map over position then."""
    p = getattr(path, "period", None)
    ok = isinstance(p, (int, float)) and not isinstance(p, bool) and math.isfinite(p) and p > 0
    return float(p) if ok else None


def check(opts) -> None:
    """At start: refuse a gain for which the learning would not converge monotonically (ValueError naming the
    option and the margin, 1 - the condition)."""
    from .loop_model import LoopModel

    c = opts.tables["ilc"]
    period = period_of(opts.path)
    bin_s = opts.dt * opts.gps_every
    model = LoopModel(opts.make_part("onboard").design, opts.onboard.kp)
    lead, worst, _ = design_law(c, model, bin_s, period if period is not None else 100.0)
    if worst >= 1.0:
        raise ValueError(f"ilc.gain = {c.gain:g}: the learning would not converge monotonically, max |Q(1 - L G)| "
                         f"= {worst:.3f} >= 1 (margin {1.0 - worst:.3f}; lead {lead:g} s, q_sigma "
                         f"{c.q_sigma:g} s): lower the gain or widen the Q-filter")
