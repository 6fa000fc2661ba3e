"""Delay-aware RCT (`--controller rct-da`): the paper's network, taught through a model of the loop and flown on
time. Beside `rct` (services/ground/rct.py), which stays the paper's reproduction.

Why: the paper's on-line update is adaptive integral action on the training signal; inside a round trip T an
integrator of gain K is stable only for K T < pi/2, so the delay bounds the learning rate
(docs/delay-compensation.md §1).

What it does at each ground sample (10 Hz), t_g on the ground's clock:
1. Time. A Kalman filter (delay_estimator.py) estimates the clocks' offset and drift and each direction's delay
   and jitter from the stamps of the fixes (NTP-style); it gives the helicopter's time now and the playout
   delay D = down delay + 4 jitter + margin.
2. Preview (packet-based control). The path sample and C_N are computed for t_at = now + D and stamped with it;
   the onboard plays each at its own time from a buffer (services/onboard/playout.py), so the path no longer
   arrives late and the down delay is a known constant.
3. Learning through the loop (modified filtered-x LMS, Lopes & Piedade 2004; a Smith predictor in the learning
   law). The fix echoes the C_N the onboard flew at its time; the ground runs the linear closed loop
   (loop_model.py, from the project's eq. 10 and LQR) on that echoed C_N and rebuilds the error the helicopter
   would have had without compensation, d = e + S*C_applied. The error the current weights would give at
   t_at is then d(t_at) - C_N(t_at), with d extrapolated along its (low-passed) rate: no loop delay is left
   inside the update, only in the slow d, so lr can be 6x the paper's.
4. Skill: what is flown is the path's lag plus the predicted disturbance scaled per axis by the prediction's
   skill at its horizon, g = E[d d_hat] / E[d_hat^2] in [0, 1], from each fix's rebuilt d against the d_hat
   played at the fix's time (exponentially weighted). A disturbance that changes within the horizon (gusts, a
   wind field met along the path) has no skill there; g -> 0 and rct-da flies PD on the previewed path.
5. Safety: C_N low-passed and clamped, weight leakage, the network's own divergence guard; learning only from
   fixes flown with this ground's compensation (comp >= 1).
Pure core: no I/O, no clock.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np

from services.clock import from_ns, to_ns
from services.ground.core import UpLinkWatch, accept_fix
from services.link.clock_model import make_clock
from services.messages import DelayEstimate, Gps, Ref

from services.onboard.core import OnboardCore
from services.onboard.playout import Playout

from .delay_estimator import DelayEstimator
from .loop_model import LoopModel
from .rct_da_config import RCTDAConfig

HOLD_S = OnboardCore.HOLD_S  # how the onboard carries a path message without preview
ESTIMATE_EVERY = 10  # ground samples between two DelayEstimate messages (1 s at 10 Hz)
SKILL_FLOOR_M = 0.01  # m: added to each moment's root, so a prediction smaller than this is flown as it is


class LoopPredictor:
    """rct-da's Smith predictor: the loop model flown on what the onboard flew, and the error it predicts for the
    time the next output will be flown (`predicted`). RCTDA trains its network on it, pi-smith
    (services/ground/pi_smith.py) integrates it.

    `config` holds the predictor's settings (an RCTDAConfig: echo, model, path_model, predict, rate_*), `design`
    the onboard's linear design (services/onboard/linear.py), kp the onboard's position gain (1/s), dt (s)."""

    preview_lead = 0.0  # s the next output is sent ahead beyond the playout delay (ilc's, for what it knows ahead)
    OWN_START = False  # config.late_path and own_clock_start apply (rct-da's own; pi-smith and ilc fly as before)

    def __init__(self, config: RCTDAConfig, design, kp: float, dt: float):
        self.config = config
        self.model = LoopModel(design, kp)
        self.dt = dt
        self._t_model = None  # time (s) the loop model's state is at
        self._c_prev = np.zeros(2)  # applied C_N at _t_model
        self._s_prev = None  # the path sample flown at _t_model (LoopPredictor._sample)
        self._rate = np.zeros(2)  # low-passed rate of the rebuilt error d (m/s)
        self._d_prev = None
        self._sent: list = []  # (t_at, C_N, C_N rate) the ground sent: the record when echo is off
        # The path's own response through the loop (no C_N), run ahead to the play time: the lag of the path the
        # loop will show, known in advance; L[tick] = x_d - y_path at that tick.
        self.path_model = LoopModel(design, kp)
        self._path_tick = 0
        self._lag: dict[int, np.ndarray] = {}
        self._t_start = None  # when the onboard began to fly the ground's path messages (s)
        self._refs: dict[int, tuple] = {}  # stamp -> (at, x, y, vx, vy) of the samples sent
        self.learned = 0
        self.d_fix = np.zeros(2)
        self.path = None  # set by the ground core: the path known in advance

    def applied(self, fix: Gps, t_fix: float) -> np.ndarray:
        """The compensation flown at t_fix: the fix's echo, or (echo off) the ground's record of what it sent."""
        if self.config.echo:
            return np.array([fix.cn_x, fix.cn_y])
        best = None
        for item in self._sent:
            if item[0] <= t_fix + 1e-9:
                best = item
        if best is None:
            return np.zeros(2)
        return best[1] + best[2] * min(t_fix - best[0], 2.0)

    def path_lag(self, t: float, path) -> np.ndarray:
        """x_d - (the loop's response to the path alone) at time t (s), running the path model ahead to t:
        [x, y] (m) then [vx, vy] (m/s)."""
        k = int(round(t / self.dt))
        w = np.empty(4)
        while self._path_tick <= k:
            tk = self._path_tick * self.dt
            (x, y, _), (vx, vy, _), _ = path.sample(tk)
            self._lag[self._path_tick] = self.path_model.behind(x, y, vx, vy)
            if self._t_start is None or tk < self._t_start:  # the onboard hovers at the origin until then
                x = y = vx = vy = 0.0
            w[:] = x, y, vx, vy
            self.path_model.advance(w)
            self._path_tick += 1
        if len(self._lag) > 2000:
            for old in [j for j in self._lag if j < k - 1500]:
                del self._lag[old]
        return self._lag.get(k, np.zeros(4))

    def predicted(self, fix: Gps, t_fix: float, e, edot, t_at: float, learn: bool = True) -> np.ndarray:
        """The error left at t_at (m) without compensation, from one fix measured at t_fix (helicopter time, s):
        e = path(t_fix) - fix position, edot likewise for velocity (m, m/s). The loop model follows what was flown;
        without the model (config.model false) it is e itself. `learn` false: a fix flown without the ground's
        compensation (what is learnt from the rebuilt error, ILC's map, leaves it alone)."""
        c = self.config
        e, edot = np.asarray(e, float), np.asarray(edot, float)
        ca = self.applied(fix, t_fix)
        lag_at = np.zeros(2)
        if self._t_start is None and fix.ref_stamp_ns >= 0 and fix.rx_ref_ns >= 0:
            # The first fix flown on a path message: from the echoed arrival, restart the path's response there.
            self._t_start = from_ns(fix.rx_ref_ns)
            self.path_model.reset()
            self._path_tick = 0
            self._lag.clear()
        if c.model and c.path_model and self.path is not None:
            # The loop model flies what the onboard flew, path and C_N: d = S*(x_flown + C_flown) - y is what is
            # left, the disturbance (slow) and the model's error.
            self._advance_model(t_fix, ca, fix)
            d = self.model.position - (fix.x, fix.y)
            dv = self.model.velocity - (fix.vx, fix.vy)
            lag_at = self.lag_now(t_at)  # the path's own lag then, known in advance
        elif c.model:
            self._advance_model(t_fix, ca)
            d = e + self.model.position  # what PD alone would have left at t_fix
            dv = edot + self.model.velocity  # and its rate, from the fix's velocity
        else:
            d, dv = e, edot
        d, dv = self._repeating_removed(t_fix, d, dv, e, learn)
        self.d_fix = d  # the disturbance rebuilt at t_fix (m): what the prediction for t_fix is scored against
        horizon = min(t_at - t_fix, c.predict_max)
        # The prediction multiplies the rate by the horizon: filter it over at least horizon x rate_share, so
        # the loop model's error in d (while C_N moves) is not amplified round the loop.
        tau = max(c.rate_tau, c.rate_share * (t_at - t_fix))
        if c.rate_from_velocity:  # the fix's velocity: no difference quotient of noisy positions
            if self._d_prev is None or t_fix > self._d_prev[0]:
                h = self.dt * 5 if self._d_prev is None else t_fix - self._d_prev[0]
                self._rate += (1.0 - math.exp(-h / tau)) * (dv - self._rate)
        elif self._d_prev is not None and t_fix > self._d_prev[0]:
            h = t_fix - self._d_prev[0]
            self._rate += (1.0 - math.exp(-h / tau)) * ((d - self._d_prev[1]) / h - self._rate)
        self._d_prev = (t_fix, d)
        if not c.model:
            return e
        return lag_at + d + (self._rate * horizon if c.predict else 0.0)

    def lag_now(self, t: float) -> np.ndarray:
        """The path's own lag through the loop at t (m), as the prediction adds it (0 before the path is flown)."""
        c = self.config
        if c.model and c.path_model and self.path is not None and self._t_start is not None:
            return self.path_lag(t, self.path)[:2]
        return np.zeros(2)

    def _repeating_removed(self, t_fix: float, d, dv, e, learn: bool):
        """What of the rebuilt error d (m) and its rate dv (m/s) at t_fix the network is to learn: all of it here;
        the ILC (ilc.py) learns the part that repeats along the path and leaves the network the rest."""
        return d, dv

    def remember(self, stamp_ns: int, at: float, xd, vd) -> None:
        """A path sample sent (stamp on the ground's clock, at: its play time or -1, position, velocity)."""
        self._refs[stamp_ns] = (at, xd[0], xd[1], vd[0], vd[1])
        if len(self._refs) > 1200:
            for key in list(self._refs)[:600]:
                del self._refs[key]

    def _sample(self, fix: Gps):
        """The path sample the fix echoes as flown: (at, x, y, vx, vy, arrival or None); None = the hover."""
        if fix.ref_stamp_ns < 0:
            return None
        rec = self._refs.get(fix.ref_stamp_ns)
        if rec is None:
            return "path"  # not in the record (should not happen): the nominal path
        rx = from_ns(fix.rx_ref_ns) if fix.rx_ref_stamp_ns == fix.ref_stamp_ns else None
        return (*rec, rx)

    def _flown_at(self, sample, t: float):
        """Path position and velocity the onboard flies at t on `sample`, as services/onboard plays it."""
        if sample is None:
            return 0.0, 0.0, 0.0, 0.0
        if sample == "path":
            (x, y, _), (vx, vy, _), _ = self.path.sample(t)
            return x, y, vx, vy
        at, x, y, vx, vy, rx = sample
        if at >= 0:
            tau = min(max(t - at, 0.0), Playout.PATH_HOLD_S)
        else:
            tau = HOLD_S if rx is None else min(max(t - rx, 0.0), HOLD_S)
        return x + vx * tau, y + vy * tau, vx, vy

    def _advance_model(self, t_fix: float, ca: np.ndarray, fix: Gps | None = None) -> None:
        """Run the loop model from its time to t_fix on what was flown: C_N linear between two echoes, and (with
        `fix`) the path as the onboard played the sample each echo names (the newer from its play time on)."""
        sample = self._sample(fix) if fix is not None else None
        if self._t_model is None:
            self._t_model, self._c_prev, self._s_prev = t_fix, ca, sample
            return
        n = int(round((t_fix - self._t_model) / self.dt))
        if n <= 0:
            return
        slope = (ca - self._c_prev) / (n * self.dt)
        w = np.empty(4)
        prev = self._s_prev
        for i in range(n):
            t = self._t_model + i * self.dt
            w[:2] = self._c_prev + slope * (i * self.dt)
            w[2:] = slope
            if fix is not None:
                use = sample if _due(sample, t) else prev
                x, y, vx, vy = self._flown_at(use, t)
                w += (x, y, vx, vy)
            self.model.advance(w)
        self._t_model, self._c_prev, self._s_prev = t_fix, ca, sample


class RCTDA(LoopPredictor):
    """The delay-aware compensator: `observe(fix, ...)` learns from one fix, `output(...)` gives C_N for a time.

    Built from its config and seed; `net_config` is the network's RCTConfig ([rct]: form, hidden, ...), `design`
    the onboard's linear design (services/onboard/linear.py), kp the onboard's position gain (1/s), dt (s)."""

    SKILL = True  # scale by the prediction's skill when config.skill_scale (ilc weighs its network its own way)
    OWN_START = True

    def __init__(self, config: RCTDAConfig, seed: int, net_config, design, kp: float, dt: float):
        from .rct import RCT

        super().__init__(config, design, kp, dt)
        c = config
        self.net = RCT(replace(net_config, lr=c.lr, kp=kp, kd=0.0, max_output=c.max_output,
                               max_rate=c.max_rate), seed)
        self._out = np.zeros(2)  # low-passed C_N
        self._net_out = np.zeros(2)  # the network's output at the last sample
        self._stepped = None  # its output after this sample's update (saves a forward pass)
        self._flown = np.zeros(2)  # C_N sent at the last sample (the low-passed output, scaled by the skill)
        self.skill_on = c.skill_scale and self.SKILL
        self.skill = np.full(2, c.skill_start)  # g per axis
        self.skill_min = self.skill.copy()
        # E[d d_hat] (m^2); with skill_warmup 0 (the old law) g starts at skill_start through it
        self._dh = np.full(2, 0.0 if c.skill_warmup > 0 else (c.skill_start - 1.0) * SKILL_FLOOR_M ** 2)
        self._hh = np.zeros(2)  # E[d_hat^2] (m^2)
        self._moments_weight = 0.0  # of the moments so far (1 - exp(-scored time / skill_tau))
        self._scored_s = 0.0  # s of scored predictions
        self._warm = False  # the warm-up is over (skill_min is the lowest g since)
        self._t_scored = None
        self._planned: deque = deque()  # (play time, d_hat): the disturbance each sample sent was flown against

    def observe(self, fix: Gps, t_fix: float, e, edot, t_at: float, xd, vd, ad, learn: bool) -> None:
        """One fix measured at t_fix (helicopter time, s): e = path(t_fix) - fix position, edot likewise for
        velocity (m, m/s); xd vd ad: the path at t_at, the time the next C_N will be flown. `learn` false: only
        the loop model follows what was flown (a fix flown in the failsafe)."""
        c = self.config
        target = self.predicted(fix, t_fix, e, edot, t_at, learn)
        if not learn:
            return
        # With the model: the error the current weights would leave at t_at (their output at the last sample:
        # the inputs move by a tenth of a second of path, and this saves a forward pass).
        e_hat = target - self._net_out if c.model else target
        self._stepped = self.net.step(xd, vd, ad, e_hat, np.zeros(2))[0]  # the output after the update
        if c.leak > 0 and self.net.active:
            self.net._theta.mul_(1.0 - c.leak)
        self.learned += 1
        if self.skill_on:
            self._score(t_fix)

    def _score(self, t_fix: float) -> None:
        """Update g with the disturbance rebuilt at t_fix against the prediction played then: the least-squares
        gain E[d d_hat] / E[d_hat^2], each moment with SKILL_FLOOR_M^2 added (g = 1 until predictions are larger)."""
        q = self._planned
        while len(q) > 1 and q[1][0] <= t_fix + 1e-9:
            q.popleft()
        if not q or q[0][0] > t_fix + 1e-9:
            return
        d_hat = q[0][1]
        if self._t_scored is not None and t_fix > self._t_scored:
            a = 1.0 - math.exp(-(t_fix - self._t_scored) / self.config.skill_tau)
            self._dh += a * (self.d_fix * d_hat - self._dh)
            self._hh += a * (d_hat * d_hat - self._hh)
            f = SKILL_FLOOR_M ** 2
            warmup = self.config.skill_warmup
            if warmup > 0:  # the moments as averages of the scores so far; skill_start fades out over warmup
                self._moments_weight += a * (1.0 - self._moments_weight)
                self._scored_s += t_fix - self._t_scored
                w = self._moments_weight
                g = np.clip((self._dh / w + f) / (self._hh / w + f), 0.0, 1.0)
                prior = math.exp(-self._scored_s / warmup)
                self.skill = prior * self.config.skill_start + (1.0 - prior) * g
                if self._scored_s >= 3 * warmup:  # the lowest g the scores gave, once the start has faded
                    self.skill_min = np.minimum(self.skill_min, self.skill) if self._warm else self.skill.copy()
                    self._warm = True
            else:
                self.skill = np.clip((self._dh + f) / (self._hh + f), 0.0, 1.0)
                self.skill_min = np.minimum(self.skill_min, self.skill)
        self._t_scored = t_fix

    def output(self, t_at: float, xd, vd, ad, period: float) -> tuple[np.ndarray, np.ndarray]:
        """C_N (m) and its rate (m/s) to fly at t_at: the network's, low-passed over `period` s and clamped."""
        c = self.config
        cn = self._stepped if self._stepped is not None else self.net.predict(xd, vd, ad)[0]
        self._stepped = None
        self._net_out = cn
        g = 1.0 if c.lowpass_tau == 0 else 1.0 - math.exp(-period / c.lowpass_tau)
        prev = self._out
        self._out = np.clip(prev + g * (cn - prev), -c.max_output, c.max_output)
        flown = self._out
        if self.skill_on:  # the lag is known in advance; only the predicted disturbance is scaled
            lag = self.lag_now(t_at)
            d_hat = self._out - lag
            self._planned.append((t_at, d_hat))
            if len(self._planned) > 600:  # no fix scored them (an outage): the oldest are of no use
                self._planned.popleft()
            flown = np.clip(lag + self.skill * d_hat, -c.max_output, c.max_output)
        # The onboard carries C_N on along this rate until the next sample: the line through the last two samples
        # (what the loop model assumes between two echoes). A low-pass derivative here spikes and the loop
        # model, fed by the echoes, would not see it.
        rate = np.clip((flown - self._flown) / period, -c.max_rate, c.max_rate)
        self._flown = flown
        if not c.echo:
            self._sent.append((t_at, flown.copy(), rate))
            if len(self._sent) > 600:
                del self._sent[:300]
        return flown.copy(), rate

    @property
    def diverged(self) -> bool:
        return self.net.diverged

    @property
    def last_message(self) -> str | None:
        return self.net.last_message

    def report(self) -> dict:
        """For the summary (services.parts.report), as the paper's RCT reports."""
        out = {"diverged": bool(self.diverged), "message": self.last_message}
        if self.skill_on:  # g per axis [x, y]: at the end, and the lowest it fell to
            out["skill"] = [round(float(v), 4) for v in self.skill]
            out["skill_min"] = [round(float(v), 4) for v in self.skill_min]
        return out


def _due(sample, t: float) -> bool:
    """Is `sample` (see RCTDA._sample) what the onboard flies at t? A preview sample only from its play time."""
    if sample is None or sample == "path":
        return True
    at, rx = sample[0], sample[5]
    if at >= 0:
        return t >= at - 1e-9
    return rx is None or t >= rx - 1e-9


class GroundCoreDA:
    """The ground station for rct-da (a services.parts.Ground): GroundCore's role (path, freshest fix, Ref every
    sample) with the delay estimator, the preview and the delay-aware learner. A fix is taken at its own time,
    stamp - age_ns."""

    delay_estimates = True  # it publishes its link estimate (`estimate`, graph.DELAY)

    def __init__(self, path, dt: float, gps_every: int, rct: RCTDA, clock, link_timeout: float = 0.5):
        self.path = path
        self.watch = UpLinkWatch(link_timeout)  # up-link silence as faults, like GroundCore
        self.rejected: dict[str, int] = {}  # reason -> fixes refused (rejects.check_message)
        self.dt = dt
        self.period = dt * gps_every
        self.rct = rct
        rct.path = path
        self.clock = clock
        c = rct.config
        self.estimator = DelayEstimator(c.common_clock, c.asym_std, c.jitter_init)
        self._fix: Gps | None = None
        self._fix_stamp = -1
        self._fresh = False
        self.fixes_used = 0
        self.playout_s = 0.0
        self._seq = 0
        self._est_seq = 0
        self._samples = 0
        self.estimate: DelayEstimate | None = None  # the latest, when one is due this tick (else None)
        self.history: list = []  # (t, summary) once a second: for the run's summary and figures

    @property
    def faults(self) -> list:
        return self.watch.faults

    def take_faults(self) -> list:
        return self.watch.take()

    def report(self) -> dict:
        return {"delay_estimate": self.estimator.summary()}

    def start_at(self, k: int, every: int) -> None:
        """A ground (re)started mid-run: its first sample is tick k (seq = k // every)."""
        self._seq = k // every

    def on_gps(self, msg: Gps, t_rx_ns: int | None = None) -> None:
        """A fix delivered at t_rx_ns (run time; the ground reads it on its own clock)."""
        if not accept_fix(msg, self.rejected):
            return
        if t_rx_ns is not None:
            self.estimator.on_fix(msg, self.clock.ground_ns(t_rx_ns))
        t_fix_ns = msg.stamp_ns - msg.age_ns  # the time the fix is of (a dropout repeats an old one)
        if t_fix_ns > self._fix_stamp:
            self._fix, self._fix_stamp, self._fresh = msg, t_fix_ns, True

    def playout_delay(self) -> float:
        c = self.rct.config
        if not c.preview:
            return 0.0
        est = self.estimator
        if not est.ready:
            return 0.0
        mean, _, jitter = est.direction("down")
        target = min(max(mean + c.playout_sigmas * jitter + c.playout_margin, 0.0), c.playout_max)
        # Move by at most half a sample period per sample: a jump of D would leave a gap in the samples' times
        # that the onboard bridges by extrapolation (a step's corner is lost in it), a fall would send them back.
        step = 0.5 * self.period
        return min(max(target, self.playout_s - step), self.playout_s + step)

    def _on_arrival(self, t_at: float, t_rx: float, xd, vd):
        """The path sample for t_at (position xd, m; velocity vd, m/s) as sent when it is expected to arrive at
        t_rx > t_at: the onboard flies it from arrival along its rate by t - t_at, so it is the path's state at
        t_rx carried back along the path's rate then, which lands on the path at arrival (a ramp's end is not
        overshot by the sample's lateness)."""
        if t_rx <= t_at:
            return xd[0], xd[1], vd[0], vd[1]
        (x, y, _), (vx, vy, _), _ = self.path.sample(t_rx)
        back = t_rx - t_at
        return x - vx * back, y - vy * back, vx, vy

    def tick(self, k: int) -> Ref:
        self.watch.step(k * self.dt, self._fresh)
        t_g_ns = self.clock.ground_ns(to_ns(k * self.dt))
        est = self.estimator
        c = self.rct.config
        own = self.rct.OWN_START
        # Until a fix echoes a path message the estimator has only the up delay, which it splits into the clocks'
        # offset and a delay (half each): a preview timed by that guess is flown late, or thrown away as older
        # than what flies. Until then the preview is timed as PD's path is: by the tick, the mission's time.
        if own and c.own_clock_start and not est.exchanged:
            now = k * self.dt
        else:
            now = est.heli_time(t_g_ns)
        self.playout_s = self.playout_delay()
        t_at = now + self.playout_s + self.rct.preview_lead
        # When the C_N sent now will be flown: at t_at with the preview, on arrival without it.
        t_fly = t_at if c.preview or not est.ready else now + max(est.direction("down")[0], 0.0)
        (xd, yd, zd), (vxd, vyd, _), (axd, ayd, _) = self.path.sample(t_at)
        if self._fresh:
            fix = self._fix
            t_fix = from_ns(fix.stamp_ns - fix.age_ns)
            (fx, fy, _), (fvx, fvy, _), _ = self.path.sample(t_fix)
            learn = fix.comp >= 1.0  # flown with this ground's compensation as sent
            self.rct.observe(fix, t_fix, (fx - fix.x, fy - fix.y), (fvx - fix.vx, fvy - fix.vy), t_fly,
                             (xd, yd), (vxd, vyd), (axd, ayd), learn)
            self.fixes_used += learn
        blind = self.watch.silent or (self._fix is not None and self._fix.comp < 1.0)
        if blind and hasattr(self.rct, "fade"):  # nobody checks the compensation (pi-smith; RCTDA has none)
            self.rct.fade(self.period)
        self._fresh = False
        cn, rate = self.rct.output(t_at, (xd, yd), (vxd, vyd), (axd, ayd), self.period)
        at_ns = to_ns(t_at) if c.preview else -1
        if at_ns >= 0 and own and c.late_path and est.ready:
            xd, yd, vxd, vyd = self._on_arrival(t_at, now + est.direction("down")[0], (xd, yd), (vxd, vyd))
        self.rct.remember(t_g_ns, t_at if at_ns >= 0 else -1.0, (xd, yd), (vxd, vyd))
        msg = Ref(stamp_ns=t_g_ns, seq=self._seq, x_d=xd, y_d=yd, z_d=zd, vx_d=vxd, vy_d=vyd,
                  cn_x=float(cn[0]), cn_y=float(cn[1]), cn_dot_x=float(rate[0]), cn_dot_y=float(rate[1]),
                  at_ns=at_ns)
        self._seq += 1
        self._samples += 1
        self.estimate = None
        if self._samples % ESTIMATE_EVERY == 0:
            s = self.estimator.summary()
            self.estimate = DelayEstimate(stamp_ns=t_g_ns, seq=self._est_seq, playout_s=self.playout_s, **s)
            self._est_seq += 1
            self.history.append((k * self.dt, {**s, "playout_s": self.playout_s}))
        return msg


def rct_da_ground(config: RCTDAConfig, opts) -> GroundCoreDA:
    """The rct-da part: a ground of its own (services.parts.Ground), built from the run's options: its network
    from [rct], the onboard's own linear model and LQR for its loop model, the ground's clock."""
    from .rct import configure_torch

    configure_torch()
    design = opts.make_part("onboard").design
    rct_da = RCTDA(config, opts.seed, opts.rct, design, opts.onboard.kp, opts.dt)
    return GroundCoreDA(opts.path, opts.dt, opts.gps_every, rct_da, make_clock(opts), opts.onboard.link_timeout)
