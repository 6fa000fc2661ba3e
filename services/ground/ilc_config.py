"""Options of the iterative learning control, `[ilc]`, and its convergence condition (torch-free: reading options
does not import torch). Its delay estimator, preview and network are rct-da's (`[rct_da]`, `[rct]`).

The learning law, per pass over the same place, is K_{j+1} = C_j + gain Q L e_j: C_j the compensation flown in
pass j (K_j when K alone is flown), L the loop model's regularised inverse (services/ground/loop_model.py), Q a
zero-phase Gaussian. The error then falls monotonically over the learnt
band when |1 - gain Q L G_s| < 1 there, G_s the loop's gain with a field whose gradient is within +-stiffness
(the force then depends on where the helicopter is: G_s = G / (1 - s G_F), G_F the loop's compliance).
`condition` computes it; `check` refuses at start a gain beyond it, naming the option and the margin (docs/ilc.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from services.plant.params import check_limits, check_numbers

LEAD_MAX_S = 2.0  # the longest lead the automatic choice tries
BAND_Q = 0.5  # the learnt band: the frequencies where Q passes at least half
REG = 0.05  # Tikhonov term of the loop's inverse: L = conj(G) / (|G|^2 + REG), so a tiny G is not inverted


_NON_NEGATIVE = ("q_sigma", "blend_s", "settle_s", "diverge_floor", "residual_share", "k_after", "stiffness",
                 "repeat_low", "preview_lead")
_SIGNED = ("net_weight",)


@dataclass(frozen=True)
class ILCConfig:
    """gain: the learning gain (each pass adds gain x the inverse-filtered error to the learnt compensation K).
    lead (s): an extra time lead on the learning; -1 = the one (0..2 s) that minimises the condition.
    q_sigma (s): width of the zero-phase Gaussian Q-filter on each pass's increment (0 = none): what is faster is
        not learnt (the learnt band is where Q >= 0.5).
    stiffness (m/s^2 per m): the largest gradient of a force that depends on where the helicopter is, that the
        convergence condition must hold for (the wind field's rms is about 1.4; along a path it peaks higher).
    net_weight: how much of rct-da's network is flown beside K; -1 = from the repeat test (1 when the disturbance
        does not repeat pass to pass, 0 when it does; K then takes over).
    repeat_low, repeat_high: the repeat test's thresholds on rho, the rms of the rebuilt disturbance less its map
        of the passes before, over its rms, over all passes: rho <= low repeats (K flown, network off), >= high
        does not (the network flown, K not).
    map_gain: how much of each new pass the map of the rebuilt disturbance M takes (the first pass: all of it).
    blend_s (s): the learnt parts enter the output (and leave the network's target) over this time.
    k_after: K is flown from this many passes after the first.
    diverge_ratio, diverge_floor (m): a pass whose rms error is more than ratio x the previous pass's and above
        the floor is divergence; on_diverge then "stop"s the learning (K kept) or "leak"s it (halved every pass).
    cell (m): the grid of the map over position, for a path without a period (a waypoint mission).
    settle_s (s): nothing is learnt for this long from the start, and after a respawn for a lap or this long if
        longer (the loop model settles on the fixes; the outage's error does not repeat).
    residual_share: what the map leaves (what does not repeat) is low-passed over residual_share x the horizon
        (the round trip and the playout delay) before rct-da's network predicts it (0 = not).
    max_output (m): clamp on the whole compensation sent (network + learnt correction).
    preview_lead (s): how much further ahead than rct-da's playout delay each sample is sent, times K's share, once
        a whole pass has shown that the force repeats (K is known a pass ahead; the network's feedback is not, so
        where it is flown there is no lead). The onboard's buffer then holds this much of the future: a loss burst
        shorter than it does not trip the failsafe; a dead link still does, once the buffer runs out.
    gradient: the learning's model of the loop includes the field's gradient along the path, estimated bin by bin
        from how the rebuilt disturbance changed with the error from one pass to the next (docs/ilc.md, "The
        field's gradient in the loop model"); each bin's error then goes through (1 - G_F S) before the filter, in
        place of the measured share of the gain.
    """

    gain: float = 0.8
    lead: float = 0.0
    q_sigma: float = 1.0
    stiffness: float = 1.5
    net_weight: float = -1.0
    repeat_low: float = 0.9
    repeat_high: float = 1.1
    map_gain: float = 0.5
    blend_s: float = 5.0
    k_after: float = 0.0
    diverge_ratio: float = 2.0
    diverge_floor: float = 0.005
    on_diverge: str = "leak"
    cell: float = 0.05
    settle_s: float = 1.0
    residual_share: float = 1.0
    max_output: float = 1.0
    preview_lead: float = 3.0
    gradient: bool = False

    def __post_init__(self):
        if self.on_diverge not in ("stop", "leak"):
            raise ValueError(f"on_diverge must be stop or leak, got {self.on_diverge!r}")
        if not isinstance(self.gradient, (bool, np.bool_)):
            raise ValueError(f"gradient must be true or false, got {self.gradient!r}")
        check_numbers(self, skip=("on_diverge", "gradient"))
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "gradient":
                continue
            if f.name == "lead":
                ok, need = v >= 0 or v == -1, ">= 0 s or -1 (chosen from the loop model)"
            elif f.name in _NON_NEGATIVE:
                ok, need = v >= 0, ">= 0"
            elif f.name in _SIGNED:
                ok, need = v == -1 or 0 <= v <= 1, "in 0..1 or -1 (from the repeat test)"
            else:
                ok, need = f.name == "on_diverge" or v > 0, "> 0"
            if not ok:
                raise ValueError(f"{f.name} must be {need}, got {v!r}")
        check_limits(self, {"k_after": ("<=", 100, " passes"), "map_gain": ("<=", 1, ""),
                            "diverge_ratio": (">", 1, ""), "preview_lead": ("<=", 10, " s")})
        if self.repeat_high <= self.repeat_low:
            raise ValueError(f"repeat_high must be > repeat_low, got {self.repeat_high!r}")


def q_of(q_sigma: float, w) -> np.ndarray:
    """The zero-phase Gaussian Q-filter's gain at w (rad/s): exp(-(sigma w)^2 / 2)."""
    return np.exp(-0.5 * (q_sigma * np.asarray(w)) ** 2)


def frequencies(bin_s: float, period: float) -> np.ndarray:
    """The pass's frequencies (rad/s): 2 pi k / period up to the bins' Nyquist."""
    return 2 * np.pi * np.arange(int(round(period / bin_s)) // 2 + 1) / period


def responses(model, w) -> tuple[np.ndarray, np.ndarray]:
    """(G, G_F) at w: the loop model's gain from C_N to position and its compliance to a force."""
    return (np.array([model.response(x) for x in w]), np.array([model.force_response(x) for x in w]))


def condition(config, lead_s: float, w, g, gf) -> float:
    """max over the learnt band, and over a field gradient in -stiffness..stiffness, of |1 - gain Q L G_s| (and
    the largest over all frequencies, if it is higher: what is not learnt must not grow either)."""
    q = q_of(config.q_sigma, w)
    learn = config.gain * q * np.exp(1j * w * lead_s) * np.conj(g) / (np.abs(g) ** 2 + REG)
    worst = 0.0
    for s in (-config.stiffness, 0.0, config.stiffness):
        x = np.abs(1.0 - learn * g / (1.0 - s * gf))
        band = x[q >= BAND_Q]
        worst = max(worst, float(np.max(band)) if band.size else 1.0, float(np.max(x)) if np.max(x) > 1 else 0.0)
    return worst


def learning_taps(config, lead_s: float, w, g, n: int, bin_s: float) -> np.ndarray:
    """The taps (2 H + 1, centred) of gain x Q L with the lead, over bins: the filter each pass's error goes
    through (circular over the n bins of a pass, cut where the taps fall below 1e-5 of their largest)."""
    spec = config.gain * q_of(config.q_sigma, w) * np.exp(1j * w * lead_s) * np.conj(g) / (np.abs(g) ** 2 + REG)
    h = np.fft.irfft(spec, n=n)
    big = np.nonzero(np.abs(h) >= 1e-5 * np.max(np.abs(h)))[0]
    dist = np.minimum(big, n - big)
    half = int(min(dist.max(), (n - 1) // 2))
    return np.concatenate([h[n - half:], h[:half + 1]]) if half else h[:1]


def compliance_taps(model, bin_s: float, n: int) -> np.ndarray:
    """(2, L): per axis, the causal taps over bins of the loop's compliance G_F (m of position per m/s^2 of a
    force along that axis), from its response at the pass's frequencies (cut where they fall below 1e-4 of the
    largest; the loop forgets a force within a few seconds)."""
    w = frequencies(bin_s, n * bin_s)
    taps = []
    for axis in (0, 1):
        resp = [np.linalg.solve(np.exp(1j * x * model.dt) * np.eye(len(model.z)) - model.Phi,
                                model._force[:, axis])[6 + axis] for x in w]
        taps.append(np.fft.irfft(np.array(resp), n=n))
    h = np.array(taps)
    big = np.nonzero(np.max(np.abs(h), axis=0) >= 1e-4 * np.max(np.abs(h)))[0]
    return h[:, :int(big[big < n // 2].max()) + 1]


def design_law(config: ILCConfig, model, bin_s: float, period: float) -> tuple[float, float, np.ndarray]:
    """(lead s, condition, learning taps) for the options: the given lead, or the one in 0..LEAD_MAX_S (in
    bins) that minimises the condition."""
    if config.lead >= 0:
        leads = [round(config.lead / bin_s) * bin_s]
    else:
        leads = [i * bin_s for i in range(int(LEAD_MAX_S / bin_s) + 1)]
    w = frequencies(bin_s, period)
    g, gf = responses(model, w)
    best = min((condition(config, lead, w, g, gf), lead) for lead in leads)
    n = max(1, int(round(period / bin_s)))
    return best[1], best[0], learning_taps(config, best[1], w, g, n, bin_s)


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
        raise ValueError(f"ilc.gain = {c.gain:g}: the learning would not converge monotonically, max |1 - L G| "
                         f"= {worst:.3f} >= 1 (margin {1.0 - worst:.3f}; lead {lead:g} s, q_sigma "
                         f"{c.q_sigma:g} s, stiffness {c.stiffness:g} m/s^2 per m): lower the gain or widen the "
                         f"Q-filter")
