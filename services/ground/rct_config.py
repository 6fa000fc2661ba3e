"""RCT options, kept free of torch so that reading options does not import it (torch takes a second to load)."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

FORMS = ("decoupled", "coupled")
ACTIVATIONS = ("tanh", "sigmoid", "relu")
ON_DIVERGE = ("zero", "reinit")


@dataclass(frozen=True)
class RCTConfig:
    """Defaults reproduce the paper's setting as far as the text allows (choices from docs/model.md §6-7).

    form: "decoupled" = one net per axis (Jung's RCT papers; each net sees its own axis' x_d, v_d and emits one
        output); "coupled" = one net with all 4 inputs and 2 outputs.
    hidden: hidden units per net (10, the prototype's; the paper's Fig. 6 is lost).
    activation: hidden nonlinearity; output layer is linear.
    lr: learning rate. With `normalised` it is the NLMS step: each update moves kp C_N + kd Ċ_N by lr·v. With a
        fix every 0.1 s (10 Hz GPS, the default) 0.05 is an adaptive integral gain of 0.5 /s, the prototype's
        (0.005 at 100 Hz). On the full plant it meets the paper's circle figures with no delay and stays stable
        with 1 s each way, where 1.5 times that oscillates (docs/results.md).
    normalised: divide the gradient step by (eps + ||∂g/∂w||²) (NLMS). Without it the effective gain depends on the
        weights; the prototype found plain descent fragile.
    eps: NLMS regulariser (the b2 term alone already gives ||∂g/∂w||² >= kp²).
    update_every: update the weights on every N-th `step` call (calls 0, N, 2N, ...); other calls only predict.
    pos_scale (m), vel_scale (m/s): input normalisation; 1 m and 0.1 m/s fit the paper's 1.5 m circle and
        0.1 m/s step.
    init_scale: hidden-layer weights ~ U(-1,1)·init_scale/sqrt(fan_in), biases ~ U(-1,1)·init_scale; the output
        layer starts at zero so the compensation starts at exactly zero (no kick to the reference at switch-on).
    forget_tau (s): while the ground is blind (the up link silent, or fixes flown in the onboard's failsafe) the
        output layer leaks with this time constant: a compensation nobody is checking goes stale, and fading it
        towards plain PD keeps it from returning out of date (docs/faults.md).
    on_diverge: "zero" = latch off: return zeros and stop learning until `reset()` (safe: plain PD);
        "reinit" = re-draw the weights from the seeded generator and keep learning.
    """

    form: str = "decoupled"
    hidden: int = 10
    activation: str = "tanh"
    lr: float = 0.05
    normalised: bool = True
    eps: float = 1e-6
    update_every: int = 1
    pos_scale: float = 1.0
    vel_scale: float = 0.1
    kp: float = 1.0  # 1/s; onboard position-loop gain (the onboard's value must be passed in)
    kd: float = 1.0  # weight of ė in v (1, so v is the velocity-command error in m/s).
    max_output: float = 1.0  # m; clamp on |C_N| per axis
    max_rate: float = 0.5  # m/s; clamp on |Ċ_N| per axis.
    init_scale: float = 1.0
    max_input: float = 1e4  # inputs (xd, vd, ad, e, ė) with |value| above this (or non-finite) are rejected.
    diverge_factor: float = 10.0  # divergence: raw |C_N| > diverge_factor·max_output (or |Ċ_N| > it·max_rate)
    forget_tau: float = 20.0
    on_diverge: str = "zero"

    def __post_init__(self):
        def bad(name, what):
            raise ValueError(f"RCTConfig.{name} must be {what}, got {getattr(self, name)!r}")

        for name, allowed in (("form", FORMS), ("activation", ACTIVATIONS), ("on_diverge", ON_DIVERGE)):
            if getattr(self, name) not in allowed:
                bad(name, f"one of {allowed}")
        if not isinstance(self.normalised, (bool, np.bool_)):
            bad("normalised", "a bool")
        for name in ("hidden", "update_every"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
                bad(name, "an integer >= 1")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type != "float":
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                bad(f.name, "a real number")
            if not math.isfinite(v):
                bad(f.name, "finite")
            if f.name == "kd":
                if v < 0:
                    bad(f.name, ">= 0")
            elif v <= 0:
                bad(f.name, "> 0")
        if self.diverge_factor < 1:
            bad("diverge_factor", ">= 1")
