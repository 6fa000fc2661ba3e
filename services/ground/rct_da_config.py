"""Options of the delay-aware RCT, `[rct_da]` (torch-free, so reading options does not import torch). The
network's own shape (form, hidden, activation, input scales, on_diverge) is the `[rct]` table's."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class RCTDAConfig:
    """lr: NLMS step on the rebuilt error (each update moves C_N by lr of it); with the loop model in the learning
        law the delay no longer bounds it (the paper's rct needs lr <= 0.05 at 1 s).
    model: learn through the loop model (modified filtered-x LMS); false = train on the delayed error (as rct).
    echo: pair the error with the compensation the onboard echoes in the fix; false = with the ground's own
        record of what it sent for that time.
    preview: send the path and C_N ahead, stamped with the time they are for, played by the onboard's buffer.
    path_model: take the path's own lag through the loop model (known ahead) out of the error before predicting.
    predict: extrapolate the rebuilt error from the fix's time to the time the new C_N will be flown, over at
        most predict_max (s).
    playout_sigmas, playout_margin (s), playout_max (s): playout delay = estimated down delay + sigmas x its
        jitter + margin, at most playout_max.
    rate_from_velocity: the rate of the error to predict with comes from the fix's velocity (else from the
        difference of two fixes' positions, which GPS noise ruins).
    rate_tau (s): low-pass of that rate, at least rate_share x the horizon; lowpass_tau (s): low-pass of C_N (safety).
    max_output (m), max_rate (m/s): clamps on C_N and its rate. leak: per-update weight leakage (sigma-mod.).
    common_clock: both ends share a clock (the delay estimator then need not estimate offset and drift).
    asym_std (s): prior on half the up/down delay asymmetry (NTP's symmetric-path assumption).
    jitter_init (s): the estimator's first guess of each direction's jitter.
    skill_scale: fly the predicted disturbance scaled per axis by its skill at the horizon it is flown at,
        g = E[d d_hat] / E[d_hat^2] clipped to [0, 1] (d rebuilt from the fixes, d_hat what was predicted for that
        time); a prediction with no skill is not flown (rct-da then flies PD on the previewed path).
    skill_tau (s): time constant of the exponentially weighted moments behind g.
    skill_start: g before any prediction is scored, in [0, 1]: 0 flies the prediction only once it is scored
        right, 1 trusts it until it is shown wrong.
    skill_warmup (s): how fast skill_start gives way to the scores: its weight is exp(-s / skill_warmup) after s
        seconds of scored predictions, and the moments are normalised by their weight so far; 0 = the law before
        issue 19's start fix (skill_start is then the moments' starting point and decays over skill_tau).
    late_path: a path sample the ground expects to arrive after its play time (while the playout delay is still
        growing) is sent so that the onboard's extrapolation along its rate lands on the path when it arrives,
        not along the rate across a corner of the path.
    own_clock_start: until a fix has echoed a path message (the delay estimator has both directions), time the
        preview by the ground's tick, the mission's time (as PD's ground samples its path), not by the
        estimator's guess of the clocks' offset from the up delay alone (half of it).
    """

    lr: float = 0.3
    model: bool = True
    echo: bool = True
    preview: bool = True
    predict: bool = True
    path_model: bool = True
    predict_max: float = 4.0  # s; the longest the rebuilt error is extrapolated over (predict)
    playout_sigmas: float = 4.0
    playout_margin: float = 0.05  # s; playout delay = estimated down delay + sigmas x its jitter + margin
    playout_max: float = 10.0  # s; the longest playout delay
    rate_tau: float = 2.0
    rate_share: float = 0.3
    rate_from_velocity: bool = True
    lowpass_tau: float = 0.2
    max_output: float = 1.0
    max_rate: float = 0.5
    leak: float = 0.0
    common_clock: bool = False
    asym_std: float = 0.01
    jitter_init: float = 0.05
    skill_scale: bool = True
    skill_tau: float = 20.0  # s
    skill_start: float = 0.0
    skill_warmup: float = 3.0
    late_path: bool = True
    own_clock_start: bool = True

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "bool":
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"{f.name} must be true or false, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
            if f.name in ("lowpass_tau", "leak", "playout_margin", "playout_sigmas", "skill_start", "skill_warmup"):
                if v < 0:
                    raise ValueError(f"{f.name} must be >= 0, got {v!r}")
            elif v <= 0:
                raise ValueError(f"{f.name} must be > 0, got {v!r}")
        if self.lr > 1.5:
            raise ValueError(f"lr must be <= 1.5 (an NLMS step above 2 diverges), got {self.lr!r}")
        if self.skill_start > 1:
            raise ValueError(f"skill_start must be <= 1, got {self.skill_start!r}")
        if self.leak >= 1:
            raise ValueError(f"leak must be < 1, got {self.leak!r}")
