"""Ground baseline `pi-smith`: the integral compensation of `pi` (pi.py) behind a Smith predictor (O. J. M. Smith,
"Closer control of loops with dead time", Chem. Eng. Progress 53(5), 1957; Normey-Rico & Camacho, *Control of
Dead-time Processes*, Springer 2007, ch. 7).

A Smith predictor feeds the controller the error the loop will have once its output takes effect:
e_s = e_measured + ŷ_delayed - ŷ_undelayed, with ŷ a model of the process. Here the process from C_N to position
is the onboard's closed loop, and its model is rct-da's (loop_model.py, via rct_da.LoopPredictor):
- `predicted` flies the model on what the onboard flew (the echoed path and C_N) and gives the error PD would
  leave at t_fly, the time the output sent now is flown (the delayed branch, and the measured error);
- a second copy of the model is driven by C_N as it leaves the ground: the onboard flies it one playout delay
  later, so its state now is the loop's response to C_N at t_fly (the undelayed branch).
The integrator then integrates e_s = predicted - ŷ_undelayed: C_N = ki ∫ e_s, Ċ_N = ki e_s, with pi's
anti-windup and fade. The delay is gone from the loop the integrator sees, so ki is bounded by the loop's own
speed, not by the round trip.

It is a Ground (services.parts.Ground), not a Compensator: the predictor needs the link's delays (the delay
estimator), the time each output will be flown (the preview, played on time by the onboard) and the onboard's
linear design, which only a ground built from the run's options has. It runs on rct-da's ground core
(GroundCoreDA), with rct-da's predictor and preview settings at their defaults.
"""
from __future__ import annotations

import numpy as np

from services.link.clock_model import make_clock
from services.messages import Gps

from .loop_model import LoopModel
from .pi import Integrator, PIConfig
from .rct_da import GroundCoreDA, LoopPredictor
from .rct_da_config import RCTDAConfig


class PISmith(LoopPredictor):
    """The pi-smith learner, in RCTDA's place in GroundCoreDA: `observe` (a fix) then `output` (C_N) per sample."""

    def __init__(self, config: PIConfig, design, kp: float, dt: float):
        super().__init__(RCTDAConfig(), design, kp, dt)  # the predictor's settings at rct-da's defaults
        self.integral = Integrator(config)
        self.undelayed = LoopModel(design, kp)  # driven by C_N as sent: its state now is the loop's at t_fly
        self._e = None  # e_s of this sample's fix (m), None without one

    def observe(self, fix: Gps, t_fix: float, e, edot, t_at: float, xd, vd, ad, learn: bool) -> None:
        target = self.predicted(fix, t_fix, e, edot, t_at)
        if learn:
            self._e = target - self.undelayed.position
            self.learned += 1

    def fade(self, elapsed_s: float) -> None:
        """Blind: the integral decays (pi's forget_tau)."""
        self.integral.fade(elapsed_s)

    def output(self, t_at: float, xd, vd, ad, period: float) -> tuple[np.ndarray, np.ndarray]:
        """C_N (m) and its rate (m/s) to fly at t_at; the undelayed model then flies them for one period."""
        rate = np.zeros(2)
        if self._e is not None:
            rate = np.array(self.integral.add(self._e, period))
            self._e = None
        cn = np.array(self.integral.c)
        w = np.empty(4)
        for i in range(int(round(period / self.dt))):  # as the onboard carries C_N along its rate
            w[:2] = cn + rate * (i * self.dt)
            w[2:] = rate
            self.undelayed.advance(w)
        return cn, rate


def pi_smith_ground(config: PIConfig, opts) -> GroundCoreDA:
    """The pi-smith part: rct-da's ground core (delay estimator, preview) flying PISmith, with the onboard's own
    linear model and LQR as its loop model."""
    design = opts.make_part("onboard").design
    learner = PISmith(config, design, opts.onboard.kp, opts.dt)
    return GroundCoreDA(opts.path, opts.dt, opts.gps_every, learner, make_clock(opts), opts.onboard.link_timeout)
