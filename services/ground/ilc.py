"""Iterative learning control across the delayed link (`--controller ilc`): rct-da's ground, plus a compensation
learnt along the path from every earlier pass. Arimoto, Kawamura & Miyazaki 1984; Bristow, Tharayil & Alleyne,
IEEE Control Systems 26(3), 2006.

A force that repeats at the same place is known a pass ahead, and against a pass a delay of seconds is short.
Over the bins of the path's phase (t mod its period, one bin per ground sample) the ground learns K, the
compensation to fly there, from the true error e = path - fix of the passes before:

    K_{j+1} = C_j + gain Q L e_j

C_j the compensation flown in pass j (K_j when K alone is flown), L the loop model's regularised inverse, Q a
zero-phase Gaussian (the learnt band). K is flown ahead at its play time in rct-da's preview, so the loop from K
to the error never passes through the link: a delay costs it nothing. It is sent preview_lead (3 s) further ahead
than the playout delay, so that the onboard's buffer outlasts a burst of loss (docs/ilc.md, "The lossy link").
What limits it is a force that depends on where the helicopter is: a wind field's gradient can be as stiff as the
position loop, so the loop the learning sees is up to many times softer than the model's in places. Each bin's share
of the gain is the model's loop gain over the one measured there from the pass before, and it weighs the error
before the filter (so K stays smooth). With `gradient` the loop model includes the field's gradient S instead,
estimated per bin from the passes: the error goes through (1 - G_F S) before the filter (off: it does not pay yet,
docs/ilc.md).

rct-da's network, the feedback across the round trip, learns what does not repeat: the rebuilt disturbance d less
its map over the phase, M. A repeat test weighs the two: rho, the rms of d less the map of the passes before over
the rms of d, over all passes (about 0.3 for the wind field, 1.15 or more for a force that does not repeat). K's
share w is 1 at rho <= repeat_low and 0 at >= repeat_high; the output is (1 - w) N + w K at the play time, so where
the disturbance does not repeat the ground is rct-da. Learning only from fixes flown with
this ground's compensation (comp = 1) on its path; a pass whose error grows past diverge_ratio stops or leaks K;
the maps are checkpointed (services/ground/checkpoint.py) and reported in the summary. A path without a period
has no passes: M is learnt over a grid of position (a place visited again after REVISIT_S) and flown. Pure core:
no I/O, no clock.
"""
from __future__ import annotations

import math

import numpy as np

from services.clock import from_ns
from services.link.clock_model import make_clock

from .ilc_config import ILCConfig, compliance_taps, design_law, period_of
from .rct_da import RCTDA, GroundCoreDA

GAP_BINS = 20  # fixes lost in a row up to this many: their bins of the map are filled by a line (a hole is a spike)
REVISIT_S = 10.0  # a cell of the position map left this long ago is visited again (a new pass)
STATE_VERSION = 3
LOCAL_S = 2.0  # s each side of a bin over which the loop's gain is measured from the pass before
LOCAL_DC = 1e-3  # m: a smaller change of the compensation flown tells nothing of the loop's gain
LOCAL_MIN = 0.05  # the lowest share of the gain a bin falls to
DECIDE = 0.2  # the repeat test is first made this far into the first pass over the map
HOLE_S = 0.25  # s: a fix flown on a preview sample older than this was flown across lost samples (a hole)
RECOVER_S = 1.0  # s after a hole whose fixes still carry the loop's response to it (the position loop's 1/kp)
GRADIENT_S = 2.0  # s each side of a bin over which the field's gradient is taken as constant, to estimate it
GRADIENT_DE = 1e-3  # m: the ridge's scale, a change of error smaller than this tells little of the gradient
GRADIENT_MAX = 5.0  # m/s^2 per m: the largest entry of the estimated gradient (the wind field's peak about 3)
GRADIENT_KEEP = 0.5  # how much of a bin's evidence on the gradient from the passes before each pass keeps
GRADIENT_LIN = 0.03  # m: a pair of passes this far off the path weighs half (the field is not linear that far)


class PhaseMap:
    """Values (n bins, 2 axes) over a periodic path's phase, bin_s s apart; read at any time, interpolated."""

    def __init__(self, period: float, bin_s: float):
        self.period, self.bin_s = period, bin_s
        self.n = max(1, int(round(period / bin_s)))
        self.bin_s = period / self.n

    def index(self, t: float) -> int:
        return int(round((t % self.period) / self.bin_s)) % self.n

    def read(self, values: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(value, rate per s) at t, linear between bins."""
        x = (t % self.period) / self.bin_s
        i = int(math.floor(x)) % self.n
        f = x - math.floor(x)
        a, b = values[i], values[(i + 1) % self.n]
        return a + f * (b - a), (b - a) / self.bin_s


class SpaceMap:
    """M over a grid of position (cell m) for a path without a period: each cell keeps the value of its earlier
    visits (`old`, what is flown) and the one being taken now; a visit REVISIT_S after the last is a new pass."""

    def __init__(self, cell: float, gain: float):
        self.cell, self.gain = cell, gain
        self.cells: dict[tuple, list] = {}  # key -> [old (2,) or None, current (2,), t_last]

    def key(self, x: float, y: float) -> tuple:
        return (int(round(x / self.cell)), int(round(y / self.cell)))

    def learn(self, key: tuple, d, t: float) -> None:
        c = self.cells.get(key)
        if c is None:
            self.cells[key] = [None, np.array(d, float), t]
            return
        if t - c[2] > REVISIT_S:  # a new visit: what the last one took joins the flown value
            c[0] = c[1].copy() if c[0] is None else c[0] + self.gain * (c[1] - c[0])
            c[1] = np.array(d, float)
        else:
            c[1] += 0.5 * (np.asarray(d, float) - c[1])
        c[2] = t

    def read(self, key: tuple) -> np.ndarray | None:
        c = self.cells.get(key)
        return None if c is None or c[0] is None else c[0]


class ILC(RCTDA):
    """rct-da's learner with the maps of the module's docstring. `ilc` its ILCConfig; the rest as RCTDA."""

    SKILL = False  # the repeat test weighs its network (rct_da.skill_scale is rct-da's alone)
    OWN_START = False  # rct_da.late_path and own_clock_start are rct-da's alone: ilc flies its start as before

    def __init__(self, ilc: ILCConfig, path, config, seed: int, net_config, design, kp: float, dt: float,
                 sample_dt: float):
        super().__init__(config, seed, net_config, design, kp, dt)
        self.ilc = c = ilc
        self.period = period_of(path)
        if self.period is not None:
            self.phase = PhaseMap(self.period, sample_dt)
            self.lead_s, self.condition, self.taps = design_law(c, self.model, self.phase.bin_s, self.period)
            n = self.phase.n
            self.M = np.zeros((n, 2))  # the rebuilt disturbance d over the phase (m)
            self.K = np.zeros((n, 2))  # the learnt compensation (m)
            self.E, self.C = np.zeros((n, 2)), np.zeros((n, 2))  # this pass's error and compensation flown (m)
            self.E0, self.C0 = np.zeros((n, 2)), np.zeros((n, 2))  # the pass before's
            self.ts, self.ts0 = np.full(n, -np.inf), np.full(n, -np.inf)  # when each bin of them was taken
            self.gb = np.ones(n)  # the learning's share of `gain` at each bin (_local_gain)
            self.D, self.D0 = np.full((n, 2), np.nan), np.full((n, 2), np.nan)  # the rebuilt d, as E and E0 (m)
            self.S = np.zeros((n, 2, 2))  # the field's gradient estimated at each bin (m/s^2 per m; gradient)
            self.SA, self.Sr = np.zeros((n, 2, 2, 2)), np.zeros((n, 2, 2))  # its normal equations, per axis
            self.hf = compliance_taps(self.model, self.phase.bin_s, n)  # the loop's compliance G_F over bins
            self.seen = np.zeros(n, bool)
            self.space = None
        else:
            self.phase, self.lead_s, self.condition, self.taps = None, 0.0, 0.0, np.ones(1)
            self.space = SpaceMap(c.cell, c.map_gain)
        self.rho = math.inf  # the repeat test: rms change of d pass to pass over its rms (inf: not known yet)
        self._t_map = None  # when the learnt part enters the output (blend_s from then)
        self._frontier = None  # K is updated up to this time of the latest pass
        self.passes: dict[int, list] = {}  # pass -> [sum e^2 (2), fixes, max |e| (2), sum |d - M|^2, sum |d|^2]
        self.frozen = False
        self.leaking = False
        self.events: list[str] = []
        self._settle_until = -math.inf
        self._last = None  # (t, d) of the last fix learnt from
        self._t_at = 0.0  # when the output of this sample will be flown
        self._ca = np.zeros(2)  # the compensation the fix being learnt from was flown with
        self._hole_until = -math.inf  # fixes up to this time were flown across a hole in the preview, or just after
        self._r, self._rv, self._r_prev = np.zeros(2), np.zeros(2), None  # the low-passed residual
        self._respawned = False
        self._wk, self._wn = 0.0, 0.0  # K's and the network's share of the output, each moved over blend_s
        self._resumed: set[int] = set()  # passes a respawn cut into: not compared by the divergence check

    # -- the maps -------------------------------------------------------------------------------------------

    def repeat_weight(self) -> float:
        """K's share of the output from the repeat test: 1 at rho <= repeat_low (the disturbance repeats), 0 at
        >= repeat_high; 1 until the test has been made (the first pass over the map)."""
        c = self.ilc
        if c.net_weight >= 0:
            return 1.0 - c.net_weight
        if self.rho == math.inf:
            return 1.0
        return min(max((c.repeat_high - self.rho) / (c.repeat_high - c.repeat_low), 0.0), 1.0)

    def _targets(self, t: float) -> tuple[float, float]:
        """(K's, the network's) share of the output at t. Before the first pass is in nothing is flown but PD
        (the network learns meanwhile: d does not depend on what is flown), and the network only once the
        repeat test has been made."""
        if self._t_map is None or t < self._t_map:
            return 0.0, 0.0
        wk = self.repeat_weight()
        known = self.rho != math.inf or self.ilc.net_weight >= 0
        return wk, (1.0 - wk) if known else 0.0

    def _weight(self, t: float) -> float:
        """K's share as flown (what the network is not to learn, of the map M)."""
        return self._wk

    def map_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The learnt disturbance M at t (m) and its rate (m/s): over the phase (what the network is not to
        learn) or, without a period, over position (flown)."""
        w = self._weight(t)
        if w == 0.0:
            return np.zeros(2), np.zeros(2)
        if self.phase is not None:
            m, rate = self.phase.read(self.M, t)
            return w * m, w * rate
        (x, y, _), (vx, vy, _), _ = self.path.sample(t)
        m = self.space.read(self.space.key(x, y))
        if m is None:
            return np.zeros(2), np.zeros(2)
        ahead = self.space.read(self.space.key(x + vx * 0.5, y + vy * 0.5))
        rate = np.zeros(2) if ahead is None else (ahead - m) / 0.5
        return w * m, w * rate

    def correction_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """K at t (m) and its rate (m/s)."""
        if self.phase is None:
            return np.zeros(2), np.zeros(2)
        return self.phase.read(self.K, t)

    def _repeating_removed(self, t_fix: float, d, dv, e, learn: bool):
        m, rate = self.map_at(t_fix)
        r, rv = d - m, dv - rate
        if self.ilc.residual_share > 0 and self._weight(t_fix) > 0 and learn:
            # What does not repeat is slow or it cannot be fed back across the round trip: low-pass it over
            # residual_share x the horizon before the network predicts it over that horizon.
            tau = self.ilc.residual_share * max(self._t_at - t_fix, self.dt)
            h = self.dt * 5 if self._r_prev is None else max(t_fix - self._r_prev, 0.0)
            g = 1.0 - math.exp(-h / tau)
            self._r += g * (r - self._r)
            self._rv += g * (rv - self._rv)
            self._r_prev = t_fix
            r, rv = self._r.copy(), self._rv.copy()
        if learn and self._t_start is not None and t_fix >= max(self._t_start + self.ilc.settle_s,
                                                                self._settle_until):
            self._learn(t_fix, np.asarray(d, float), np.asarray(e, float))
        return r, rv

    def _learn(self, t: float, d: np.ndarray, e: np.ndarray) -> None:
        c = self.ilc
        if self.phase is None:
            self._count(t, e, 0.0, 0.0)
            (x, y, _), _, _ = self.path.sample(t)
            self.space.learn(self.space.key(x, y), d, t)
            if self._t_map is None:
                self._t_map = t + REVISIT_S
            return
        b = self.phase.index(t)
        # The repeat test: d against the map of the passes before, at this bin, before the map moves.
        self._count(t, e, float(np.sum((d - self.M[b]) ** 2)) if self.seen[b] else 0.0,
                    float(np.sum(d * d)) if self.seen[b] else 0.0)
        last, self._last = self._last, (t, d)
        gap = 0 if last is None else int(round((t - last[0]) / self.phase.bin_s))
        if not 1 < gap <= GAP_BINS:
            gap = 1
        for i in range(gap):  # the bins of fixes lost or dropped since the last one: a line between the two
            f = (i + 1) / gap
            bi = (b - gap + 1 + i) % self.phase.n
            v = d if gap == 1 else last[1] + f * (d - last[1])
            if self.seen[bi]:
                self.M[bi] += c.map_gain * (v - self.M[bi])
            else:
                self.M[bi], self.seen[bi] = v, True
        if self._t_map is None:
            self._t_map = t + self.period * (1.0 + c.k_after)
        if t > self._hole_until:  # across a hole, what was flown is not K but an extrapolation: not learnt from
            self._keep(b, t, e, self._ca, d)
        half = (len(self.taps) - 1) // 2
        until = t - half * self.phase.bin_s
        if self._frontier is None:
            self._frontier = until - self.phase.bin_s
        steps = min(int(round((until - self._frontier) / self.phase.bin_s)), self.phase.n)
        for i in range(1, steps + 1):
            self._update_bin(self._frontier + i * self.phase.bin_s, t)
        if steps > 0:
            self._frontier += steps * self.phase.bin_s

    def _keep(self, b: int, t: float, e, ca, d=None) -> None:
        """This pass's error e, compensation flown ca and rebuilt disturbance d (m; None: not rebuilt) at bin b,
        from a fix of time t (s)."""
        if t - self.ts[b] > 0.5 * self.period:  # the first fix of this pass at the bin: the last pass's moves back
            self.E0[b], self.C0[b], self.D0[b], self.ts0[b] = self.E[b], self.C[b], self.D[b], self.ts[b]
        self.E[b], self.C[b], self.ts[b] = e, ca, t
        self.D[b] = np.nan if d is None else d

    def also(self, fix, t_fix: float, e) -> None:
        """A fix the ground core did not learn from (it takes the freshest per sample: one that came late, after a
        fresher one, or with another in the same sample period): its error and compensation flown go into K's
        data if its bin has none this pass. It does not go through the loop model, which runs forward in time,
        so M does not learn from it. With 0.2 s of jitter about one in seven fixes comes so."""
        if self.phase is None or fix.comp < 1.0 or self._t_start is None:
            return
        if t_fix < max(self._t_start + self.ilc.settle_s, self._settle_until) or t_fix <= self._hole_until:
            return
        if self._across_hole(fix, t_fix):
            return
        b = self.phase.index(t_fix)
        if t_fix - self.ts[b] > 0.5 * self.period:
            self._keep(b, t_fix, np.asarray(e, float), self.applied(fix, t_fix))

    def _across_hole(self, fix, t_fix: float) -> bool:
        """The fix at t_fix was flown on a preview sample older than HOLE_S: across lost samples."""
        flown = self._sample(fix)
        return isinstance(flown, tuple) and flown[0] >= 0 and t_fix - flown[0] > HOLE_S

    def _update_bin(self, t_u: float, now: float) -> None:
        """K at the bin of t_u for the next pass: the compensation flown there this pass + the taps over this
        pass's error around it. With K alone flown that is K + (...); with the network flown, K is what
        would have done better than it."""
        n, b = self.phase.n, self.phase.index(t_u)
        if self.frozen:
            if self.leaking:
                self.K[b] *= 0.5
            return
        half = (len(self.taps) - 1) // 2
        idx = (b + np.arange(-half, half + 1)) % n
        fresh = now - self.ts < 0.5 * self.period
        # A bin without a fix this pass (loss, an outage, not learnt from) counts as no error there.
        err = np.where(fresh[idx, None], self.E[idx], 0.0)
        if self.ilc.gradient:
            self._gradient(b, fresh, now)
            step = self.taps @ self._through_gradient(b, half, fresh)
        else:
            self._local_gain(b, fresh, now)
            # Each bin's share weighs its error before the filter, not the step after it: a share that changes from
            # one bin to the next then moves K smoothly, where a step scaled bin by bin put a jump in K at each
            # change.
            step = self.taps @ (self.gb[idx, None] * err)
        base = self.C[b] if fresh[b] else self.K[b]
        self.K[b] = np.clip(base + step, -self.ilc.max_output, self.ilc.max_output)

    def _through_gradient(self, b: int, half: int, fresh: np.ndarray) -> np.ndarray:
        """This pass's error over the bins b +- half, through (1 - G_F S): with the field's gradient S the loop
        from C to the error is (1 - G_F S)^-1 G, so G's inverse (the taps) after this is the loop's inverse. G_F
        is causal: the error from len(hf) bins before the window on enters it."""
        n, lf = self.phase.n, self.hf.shape[1]
        ext = (b + np.arange(-half - lf + 1, half + 1)) % n
        err = np.where(fresh[ext, None], self.E[ext], 0.0)
        force = np.einsum("kij,kj->ki", self.S[ext], err)
        moved = np.column_stack([np.convolve(force[:, a], self.hf[a])[lf - 1:lf + 2 * half] for a in (0, 1)])
        return err[lf - 1:] - moved

    def _gradient(self, b: int, fresh: np.ndarray, now: float) -> None:
        """The field's gradient S at bin b, from this pass against the one before over GRADIENT_S each side: the
        rebuilt disturbance moves with the error as dd = G_F (S de) (d = -G_F f, the force f = f_path - S e off
        the path), so each row of S is a ridge fit of dd on G_F de. The evidence of the passes before is kept at
        GRADIENT_KEEP a pass, and a pair of passes far off the path weighs less (its secant is not the tangent)."""
        n, lf = self.phase.n, self.hf.shape[1]
        w = int(round(GRADIENT_S / self.phase.bin_s))
        ext = (b + np.arange(-w - lf + 1, w + 1)) % n
        both = fresh[ext] & (now - self.ts0[ext] < 1.5 * self.period)
        de = np.where(both[:, None], self.E[ext] - self.E0[ext], 0.0)
        dd = (self.D - self.D0)[ext[lf - 1:]]
        rows = both[lf - 1:] & np.isfinite(dd).all(axis=1)
        if np.count_nonzero(rows) < w:
            return
        ridge = np.count_nonzero(rows) * (GRADIENT_DE * abs(self.hf[0].sum())) ** 2
        off = np.maximum(np.abs(self.E[ext]).max(axis=1), np.abs(self.E0[ext]).max(axis=1))[lf - 1:]
        wt = (1.0 / (1.0 + (off / GRADIENT_LIN) ** 2))[rows]  # a secant far off the path is not the tangent on it
        for a in (0, 1):
            phi = np.column_stack([np.convolve(de[:, k], self.hf[a])[lf - 1:lf + 2 * w] for k in (0, 1)])[rows]
            self.SA[b, a] = GRADIENT_KEEP * self.SA[b, a] + (phi.T * wt) @ phi
            self.Sr[b, a] = GRADIENT_KEEP * self.Sr[b, a] + (phi.T * wt) @ dd[rows, a]
            s = np.linalg.solve(self.SA[b, a] + ridge * np.eye(2), self.Sr[b, a])
            self.S[b, a] = np.clip(s, -GRADIENT_MAX, GRADIENT_MAX)

    def _local_gain(self, b: int, fresh: np.ndarray, now: float) -> None:
        """The learning's own share of `gain` at bin b: the model's loop gain over the one measured there, the
        largest change of compensation flown within LOCAL_S of b from the pass before over the largest change of
        error it made (at most 1). Where a field's gradient nears the position loop's own stiffness the loop is
        several times softer than the model (docs/ilc.md): the step is cut by as much, so it does not overshoot."""
        half = int(round(LOCAL_S / self.phase.bin_s))
        idx = (b + np.arange(-half, half + 1)) % self.phase.n
        both = fresh[idx] & (now - self.ts0[idx] < 1.5 * self.period)
        if np.count_nonzero(both) < half:
            return
        de = np.max(np.abs(self.E[idx][both] - self.E0[idx][both]))
        dc = np.max(np.abs(self.C[idx][both] - self.C0[idx][both]))
        if dc > LOCAL_DC:
            self.gb[b] = min(max(dc / max(de, 1e-9), LOCAL_MIN), 1.0)

    def _count(self, t: float, e: np.ndarray, dm2: float, d2: float) -> None:
        """Per pass: the error's sum of squares, fixes and max per axis, and the repeat test's sums; at a new
        pass the divergence check and the repeat test of the pass that ended."""
        j = int(t // self.period) if self.period else 0
        if j not in self.passes:
            self._check(j - 1, j - 2)
            self._repeat(j - 1)
            self.passes[j] = [np.zeros(2), 0, np.zeros(2), 0.0, 0.0]
        p = self.passes[j]
        p[0] += e * e
        p[1] += 1
        p[2] = np.maximum(p[2], np.abs(e))
        p[3] += dm2
        p[4] += d2
        if self.rho == math.inf and p[4] > 0 and p[1] > DECIDE * (self.phase.n if self.phase else 1):
            self._repeat(j)  # the first pass over the map: decide within it, not a pass late

    def _repeat(self, j: int) -> None:
        """rho over every pass over the map up to j (sums of squares): one pass's is noisy."""
        dm2 = sum(p[3] for i, p in self.passes.items() if i <= j)
        d2 = sum(p[4] for i, p in self.passes.items() if i <= j)
        if d2 > 0:
            self.rho = math.sqrt(dm2 / d2)

    def _check(self, j: int, before: int) -> None:
        if self.frozen or j not in self.passes or before not in self.passes or {j, before} & self._resumed:
            return
        a, b = self.rms(j), self.rms(before)
        if a > self.ilc.diverge_ratio * b and a > self.ilc.diverge_floor:
            self.frozen = True
            self.leaking = self.ilc.on_diverge == "leak"
            what = "leaking K (halved every pass)" if self.leaking else "K kept, learning stopped"
            self.events.append(f"pass {j}: rms error {a * 100:.2f} cm > {self.ilc.diverge_ratio:g} x "
                               f"{b * 100:.2f} cm of pass {before}: divergence, {what}")

    def rms(self, j: int) -> float:
        """The worse axis's rms error (m) over the fixes learnt from in pass j."""
        s, n = self.passes[j][0], self.passes[j][1]
        return float(np.sqrt(np.max(s) / max(n, 1)))

    # -- what is sent ---------------------------------------------------------------------------------------

    def observe(self, fix, t_fix: float, e, edot, t_at: float, xd, vd, ad, learn: bool) -> None:
        self._t_at = t_at
        self._ca = self.applied(fix, t_fix)
        if self._across_hole(fix, t_fix):
            self._hole_until = t_fix + RECOVER_S
        if self._respawned and self._t_model is None:
            self._resume_model(fix, t_fix)
        if not learn:
            # A fix flown in the failsafe: the onboard's buffer ran dry. Samples sent the lead ahead would leave it
            # flying its last old sample, extrapolated along a line, until they are due (1.4 m off a 15 s circle
            # after a respawn that took 8 s): the lead starts again from 0 (_lead), as at the start.
            self.preview_lead = 0.0
        if self.ilc.net_weight == 0:  # no network: only the loop model and the maps learn
            self.predicted(fix, t_fix, e, edot, t_at, learn)
            return
        super().observe(fix, t_fix, e, edot, t_at, xd, vd, ad, learn)

    def output(self, t_at: float, xd, vd, ad, period: float):
        lim, rlim = self.ilc.max_output, self.config.max_rate
        if self.ilc.net_weight == 0:
            cn, rate = np.zeros(2), np.zeros(2)
        else:
            cn, rate = super().output(t_at, xd, vd, ad, period)
        step = 1.0 if self.ilc.blend_s == 0 else period / self.ilc.blend_s
        wk, wn = self._targets(t_at)
        self._wk += min(max(wk - self._wk, -step), step)
        self._wn += min(max(wn - self._wn, -step), step)
        if self.phase is None:  # over position: the map of d is flown beside the network (so no preview_lead)
            m, mr = self.map_at(t_at)
            return np.clip(cn + m, -lim, lim), np.clip(rate + mr, -rlim, rlim)
        self._lead(period)
        k, kr = self.correction_at(t_at)
        return (np.clip(self._wn * cn + self._wk * k, -lim, lim),
                np.clip(self._wn * rate + self._wk * kr, -rlim, rlim))

    def _lead(self, period: float) -> None:
        """The next sample's lead beyond the playout delay: preview_lead times K's share, once a whole pass over
        the map has shown that the force repeats (the network's feedback cannot be sent ahead: its prediction would
        reach that much further, so where the force does not repeat there is no lead; the test made within the
        first pass can still change its mind). It moves by at most 0.4 of a sample period per sample: with the
        playout delay's half, the play times sent keep increasing."""
        last = max(self.passes, default=0)
        whole = any(p[4] > 0 for j, p in self.passes.items() if j < last)
        known = whole if self.ilc.net_weight < 0 else True
        target = self.ilc.preview_lead * self.repeat_weight() if known and self.config.preview else 0.0
        step = 0.4 * period
        self.preview_lead += min(max(target - self.preview_lead, -step), step)

    # -- respawn ---------------------------------------------------------------------------------------------

    def _resume_model(self, fix, t_fix: float) -> None:
        """A respawned ground's first fix: the loop model starts where the map says the loop is (d = M). Nothing is
        learnt for a period (settle_s if longer): the error then is the outage's and the new network's, not one
        that repeats (learnt, it spoilt the next lap), so the lap after flies the map as checkpointed."""
        m, rate = self.map_at(t_fix)
        self._t_model, self._c_prev, self._s_prev = t_fix, np.array([fix.cn_x, fix.cn_y]), self._sample(fix)
        self.model.z[6:8] = (fix.x + m[0], fix.y + m[1])
        self.model.z[4:6] = (fix.vx + rate[0], fix.vy + rate[1])
        self._settle_until = t_fix + max(self.ilc.settle_s, self.period or 0.0)
        if self.period is not None:
            self._resumed.update(int(t // self.period) for t in (t_fix, self._settle_until))

    ARRAYS = ("M", "K", "E", "C", "E0", "C0", "ts", "ts0", "gb", "seen", "D", "D0", "S", "SA", "Sr")

    def map_state(self) -> dict:
        """What a respawned ground needs to resume with the learnt maps (plain numbers and lists)."""
        if self.phase is None:
            cells = [[list(k), None if v[0] is None else v[0].tolist(), v[1].tolist(), v[2]]
                     for k, v in self.space.cells.items()]
            arrays = {}
        else:
            cells = []
            arrays = {a: getattr(self, a).tolist() for a in self.ARRAYS}
        return {"version": STATE_VERSION, "bins": self.phase.n if self.phase else 0, "arrays": arrays,
                "cells": cells, "t_map": self._t_map, "frontier": self._frontier, "t_start": self._t_start,
                "rho": None if self.rho == math.inf else self.rho, "weights": [self._wk, self._wn],
                "preview_lead": self.preview_lead,
                "frozen": self.frozen, "leaking": self.leaking, "events": list(self.events),
                "passes": {str(j): [p[0].tolist(), p[1], p[2].tolist(), p[3], p[4]] for j, p in self.passes.items()}}

    def load_map(self, state: dict) -> None:
        """Resume from map_state(); ValueError (what is wrong) unless it fits this ground and is finite."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError("ilc map: not a map of this version")
        n = self.phase.n if self.phase else 0
        if state.get("bins") != n:
            raise ValueError(f"ilc map: {state.get('bins')!r} bins, expected {n}")
        scalars = (state["t_map"], state["frontier"], state["t_start"], state["rho"], state.get("preview_lead", 0.0))
        if not all(v is None or (isinstance(v, (int, float)) and math.isfinite(v)) for v in scalars):
            raise ValueError(f"ilc map: times {scalars!r} not finite numbers")
        passes = {int(j): [np.array(p[0], float), int(p[1]), np.array(p[2], float), float(p[3]), float(p[4])]
                  for j, p in state["passes"].items()}
        arrays = {}
        for a in (self.ARRAYS if self.phase else ()):
            v = np.asarray(state["arrays"].get(a), dtype=bool if a == "seen" else float)
            if v.shape != getattr(self, a).shape or (a not in ("ts", "ts0", "seen", "D", "D0") and not np.isfinite(v).all()):
                raise ValueError(f"ilc map: {a} not {getattr(self, a).shape} finite numbers")
            arrays[a] = v
        for a, v in arrays.items():
            setattr(self, a, v)
        if self.space is not None:
            for k, old, cur, t in state.get("cells", []):
                self.space.cells[tuple(k)] = [None if old is None else np.array(old, float), np.array(cur, float),
                                              float(t)]
        self._t_map, self._frontier, self._t_start = scalars[:3]
        self.rho = math.inf if scalars[3] is None else float(scalars[3])
        self.preview_lead = min(max(float(scalars[4] or 0.0), 0.0), self.ilc.preview_lead)
        self._wk, self._wn = (float(v) for v in state["weights"])
        self.frozen, self.leaking = bool(state["frozen"]), bool(state["leaking"])
        self.events = [str(e) for e in state["events"]]
        self.passes = passes
        self._respawned = True

    def report(self) -> dict:
        out = super().report()
        passes = [{"pass": j, "fixes": p[1], "rms_cm": round(self.rms(j) * 100, 4),
                   "max_cm": [round(float(x) * 100, 4) for x in p[2]],
                   "rho": round(math.sqrt(p[3] / p[4]), 4) if p[4] > 0 else None}
                  for j, p in sorted(self.passes.items())]
        ilc = {"period_s": self.period, "gain": self.ilc.gain, "lead_s": self.lead_s, "q_sigma": self.ilc.q_sigma,
               "stiffness": self.ilc.stiffness, "condition": round(self.condition, 6),
               "margin": round(1.0 - self.condition, 6), "rho": None if self.rho == math.inf else round(self.rho, 4),
               "repeat_weight": round(self.repeat_weight(), 4), "preview_lead_s": round(self.preview_lead, 4),
               "frozen": self.frozen, "events": self.events,
               "passes": passes}
        if self.phase is not None:  # the learnt maps, to plot against the true force
            ilc["map"] = {"phase_s": [round(i * self.phase.bin_s, 6) for i in range(self.phase.n)],
                          "m": np.round(self.M, 7).tolist(), "k": np.round(self.K, 7).tolist(),
                          "gain": np.round(self.gb, 4).tolist()}
            if self.ilc.gradient:  # the field's gradient as estimated, [[xx, xy], [yx, yy]] per bin
                ilc["map"]["gradient"] = np.round(self.S, 4).tolist()
        else:
            ilc["map"] = {"cells": [[k[0] * self.space.cell, k[1] * self.space.cell, *v[0].round(7).tolist()]
                                    for k, v in self.space.cells.items() if v[0] is not None]}
        out["ilc"] = ilc
        return out


class GroundCoreILC(GroundCoreDA):
    """rct-da's ground (GroundCoreDA) flying ILC: every fix that arrives is learnt from, not only the freshest of
    each sample period (ILC.also)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._arrived: list = []  # fixes accepted since the last sample

    def on_gps(self, msg, t_rx_ns: int | None = None) -> None:
        refused = sum(self.rejected.values())
        super().on_gps(msg, t_rx_ns)
        if sum(self.rejected.values()) == refused:
            self._arrived.append(msg)

    def tick(self, k: int):
        taken = self._fix if self._fresh else None
        for fix in self._arrived:
            if fix is not taken and self.path is not None:
                t_fix = from_ns(fix.stamp_ns - fix.age_ns)
                (x, y, _), _, _ = self.path.sample(t_fix)
                self.rct.also(fix, t_fix, (x - fix.x, y - fix.y))
        self._arrived.clear()
        return super().tick(k)


def ilc_ground(config: ILCConfig, opts) -> GroundCoreDA:
    """The ilc part (services.parts.Ground): rct-da's ground ([rct_da], its network from [rct]) flying ILC."""
    from .rct import configure_torch

    configure_torch()
    design = opts.make_part("onboard").design
    learner = ILC(config, opts.path, opts.rct_da, opts.seed, opts.rct, design, opts.onboard.kp, opts.dt,
                  opts.dt * opts.gps_every)
    return GroundCoreILC(opts.path, opts.dt, opts.gps_every, learner, make_clock(opts), opts.onboard.link_timeout)
