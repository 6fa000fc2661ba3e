"""Iterative learning control across the delayed link (`--controller ilc`): rct-da's ground, plus what it learns
along the path from every earlier pass. Arimoto, Kawamura & Miyazaki 1984; Bristow, Tharayil & Alleyne, IEEE
Control Systems 26(3), 2006.

A force that repeats at the same place is known a lap ahead, and against a lap a delay of seconds is short. Over
the bins of the path's phase (t mod its period, one bin per ground sample) the ground keeps two maps:
- M, the disturbance: the error PD alone would have had, d, rebuilt by rct-da's loop model from each fix and the
  compensation it echoes; each pass takes map_gain of the new value. It is flown ahead, at the play time, in
  rct-da's preview, so no prediction and no delay enter it; rct-da's network learns only d - M, what does not
  repeat (the paper's vibration, turbulence).
- K, the correction learnt from the true error e (path - fix), K_{j+1} = Q (K_j + L e_j), L = gain with a time
  lead, Q a zero-phase Gaussian: it takes out what flying M as the compensation leaves (the loop's own lag of it,
  the loop model's error). d does not depend on the compensation flown (superposition), so neither M nor the
  network sees K: the lap-to-lap error falls monotonically when max |Q (1 - L G)| < 1 (ilc_config.condition).
The output is network + M + K at the play time. Learning only from fixes flown with this ground's compensation
(comp = 1) on its path; a pass whose error grows past diverge_ratio stops or leaks K; the maps are checkpointed
(services/ground/checkpoint.py) and reported in the summary. A path without a period has no passes: only M is
learnt, over a grid of position (a place visited again after REVISIT_S). Pure core: no I/O, no clock.
"""
from __future__ import annotations

import math

import numpy as np

from services.link.clock_model import make_clock

from .ilc_config import ILCConfig, design_law, period_of
from .rct_da import RCTDA, GroundCoreDA

GAP_BINS = 20  # fixes lost in a row up to this many: their bins of the map are filled by a line (a hole is a spike)
REVISIT_S = 10.0  # a cell of the position map left this long ago is visited again (a new pass)
STATE_VERSION = 1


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

    def __init__(self, ilc: ILCConfig, path, config, seed: int, net_config, design, kp: float, dt: float,
                 sample_dt: float):
        super().__init__(config, seed, net_config, design, kp, dt)
        self.ilc = c = ilc
        self.period = period_of(path)
        if self.period is not None:
            self.phase = PhaseMap(self.period, sample_dt)
            self.lead_s, self.condition, self.q = design_law(c, self.model, self.phase.bin_s, self.period)
            self.lead_bins = int(round(self.lead_s / self.phase.bin_s))
            n = self.phase.n
            self.M = np.zeros((n, 2))
            self.K = np.zeros((n, 2))
            self.Kp = np.zeros((n, 2))  # K as flown in the latest pass, bin by bin
            self.E = np.zeros((n, 2))  # the error of the latest pass
            self.ts = np.full(n, -np.inf)  # when each bin of E / Kp was taken
            self.seen = np.zeros(n, bool)
            self.space = None
        else:
            self.phase, self.lead_s, self.condition, self.q, self.lead_bins = None, 0.0, 0.0, np.ones(1), 0
            self.space = SpaceMap(c.cell, c.map_gain)
        self._t_map = None  # when the map enters the output (blend_s from then)
        self._frontier = None  # K is updated up to this time of the latest pass
        self.passes: dict[int, list] = {}  # pass -> [sum e^2 (2), fixes, max |e| (2)]
        self.frozen = False
        self.leaking = False
        self.events: list[str] = []
        self._settle_until = -math.inf
        self._last = None  # (t, d) of the last fix learnt from
        self._t_at = 0.0  # when the output of this sample will be flown
        self._r, self._rv, self._r_prev = np.zeros(2), np.zeros(2), None  # the low-passed residual
        self._respawned = False
        self._resumed: set[int] = set()  # passes a respawn cut into: not compared by the divergence check

    # -- the maps -------------------------------------------------------------------------------------------

    def _weight(self, t: float) -> float:
        if self._t_map is None:
            return 0.0
        return 1.0 if self.ilc.blend_s == 0 else min(max((t - self._t_map) / self.ilc.blend_s, 0.0), 1.0)

    def map_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The learnt disturbance M at t (m) and its rate (m/s), as flown (weighted in over blend_s)."""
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
        if self.ilc.residual_share > 0 and self._t_map is not None and learn:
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
        self._count(t, e)
        if self.phase is None:
            (x, y, _), _, _ = self.path.sample(t)
            self.space.learn(self.space.key(x, y), d, t)
            if self._t_map is None:
                self._t_map = t + REVISIT_S
            return
        b = self.phase.index(t)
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
            self._t_map = t + self.period
        t_k = self._t_map + self.ilc.blend_s + self.ilc.k_after * self.period
        if t < t_k:
            return  # K learns once the map has settled over whole passes: the error then changes only with K
        ramp = 1.0 if self.ilc.blend_s == 0 else min((t - t_k) / self.ilc.blend_s, 1.0)  # no step where it begins
        self.E[b], self.Kp[b], self.ts[b] = ramp * e, self.K[b], t
        half = (len(self.q) - 1) // 2
        until = t - (half + self.lead_bins) * self.phase.bin_s
        if self._frontier is None:
            self._frontier = until - self.phase.bin_s
        steps = min(int(round((until - self._frontier) / self.phase.bin_s)), self.phase.n)
        for i in range(1, steps + 1):
            self._update_bin(self._frontier + i * self.phase.bin_s, t)
        if steps > 0:
            self._frontier += steps * self.phase.bin_s

    def _update_bin(self, t_u: float, now: float) -> None:
        """K at the bin of t_u for the next pass: Q (Kp + gain E led by lead_bins), over the bins of this pass."""
        n, b = self.phase.n, self.phase.index(t_u)
        if self.frozen:
            if self.leaking:
                self.K[b] *= 0.5
            return
        half = (len(self.q) - 1) // 2
        idx = (b + np.arange(-half, half + 1)) % n
        led = (idx + self.lead_bins) % n
        fresh = now - self.ts < 0.5 * self.period
        # A bin without a fix this pass (loss, an outage, not learnt from) counts as no change there.
        kp = np.where(fresh[idx, None], self.Kp[idx], self.K[idx])
        err = np.where(fresh[led, None], self.E[led], 0.0)
        self.K[b] = np.clip(self.q @ (kp + self.ilc.gain * err), -self.ilc.max_output, self.ilc.max_output)

    def _count(self, t: float, e: np.ndarray) -> None:
        """Per pass: the error's sum of squares, fixes and max per axis; the divergence check at a new pass."""
        j = int(t // self.period) if self.period else 0
        if j not in self.passes:
            self._check(j - 1, j - 2)
            self.passes[j] = [np.zeros(2), 0, np.zeros(2)]
        p = self.passes[j]
        p[0] += e * e
        p[1] += 1
        p[2] = np.maximum(p[2], np.abs(e))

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
        s, n, _ = self.passes[j]
        return float(np.sqrt(np.max(s) / max(n, 1)))

    # -- what is sent ---------------------------------------------------------------------------------------

    def observe(self, fix, t_fix: float, e, edot, t_at: float, xd, vd, ad, learn: bool) -> None:
        self._t_at = t_at
        if self._respawned and self._t_model is None:
            self._resume_model(fix, t_fix)
        super().observe(fix, t_fix, e, edot, t_at, xd, vd, ad, learn)

    def output(self, t_at: float, xd, vd, ad, period: float):
        cn, rate = super().output(t_at, xd, vd, ad, period)
        m, mr = self.map_at(t_at)
        k, kr = self.correction_at(t_at)
        lim = self.ilc.max_output
        return np.clip(cn + m + k, -lim, lim), np.clip(rate + mr + kr, -self.config.max_rate, self.config.max_rate)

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

    ARRAYS = ("M", "K", "Kp", "E", "ts", "seen")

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
                "frozen": self.frozen, "leaking": self.leaking, "events": list(self.events),
                "passes": {str(j): [p[0].tolist(), p[1], p[2].tolist()] for j, p in self.passes.items()}}

    def load_map(self, state: dict) -> None:
        """Resume from map_state(); ValueError (what is wrong) unless it fits this ground and is finite."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError("ilc map: not a map of this version")
        n = self.phase.n if self.phase else 0
        if state.get("bins") != n:
            raise ValueError(f"ilc map: {state.get('bins')!r} bins, expected {n}")
        scalars = (state["t_map"], state["frontier"], state["t_start"])
        if not all(v is None or (isinstance(v, (int, float)) and math.isfinite(v)) for v in scalars):
            raise ValueError(f"ilc map: times {scalars!r} not finite numbers")
        passes = {int(j): [np.array(p[0], float), int(p[1]), np.array(p[2], float)]
                  for j, p in state["passes"].items()}
        arrays = {}
        for a in (self.ARRAYS if self.phase else ()):
            v = np.asarray(state["arrays"].get(a), dtype=bool if a == "seen" else float)
            if v.shape != getattr(self, a).shape or (a not in ("ts", "seen") and not np.isfinite(v).all()):
                raise ValueError(f"ilc map: {a} not {getattr(self, a).shape} finite numbers")
            arrays[a] = v
        for a, v in arrays.items():
            setattr(self, a, v)
        if self.space is not None:
            for k, old, cur, t in state.get("cells", []):
                self.space.cells[tuple(k)] = [None if old is None else np.array(old, float), np.array(cur, float),
                                              float(t)]
        self._t_map, self._frontier, self._t_start = scalars
        self.frozen, self.leaking = bool(state["frozen"]), bool(state["leaking"])
        self.events = [str(e) for e in state["events"]]
        self.passes = passes
        self._respawned = True

    def report(self) -> dict:
        out = super().report()
        passes = [{"pass": j, "fixes": p[1], "rms_cm": round(self.rms(j) * 100, 4),
                   "max_cm": [round(float(x) * 100, 4) for x in p[2]]} for j, p in sorted(self.passes.items())]
        ilc = {"period_s": self.period, "gain": self.ilc.gain, "lead_s": self.lead_s, "q_sigma": self.ilc.q_sigma,
               "condition": round(self.condition, 6), "margin": round(1.0 - self.condition, 6),
               "frozen": self.frozen, "events": self.events, "passes": passes}
        if self.phase is not None:  # the learnt maps, to plot against the true force
            ilc["map"] = {"phase_s": [round(i * self.phase.bin_s, 6) for i in range(self.phase.n)],
                          "m": np.round(self.M, 7).tolist(), "k": np.round(self.K, 7).tolist()}
        else:
            ilc["map"] = {"cells": [[k[0] * self.space.cell, k[1] * self.space.cell, *v[0].round(7).tolist()]
                                    for k, v in self.space.cells.items() if v[0] is not None]}
        out["ilc"] = ilc
        return out


def ilc_ground(config: ILCConfig, opts) -> GroundCoreDA:
    """The ilc part (services.parts.Ground): rct-da's ground ([rct_da], its network from [rct]) flying ILC."""
    from .rct import configure_torch

    configure_torch()
    design = opts.make_part("onboard").design
    learner = ILC(config, opts.path, opts.rct_da, opts.seed, opts.rct, design, opts.onboard.kp, opts.dt,
                  opts.dt * opts.gps_every)
    return GroundCoreDA(opts.path, opts.dt, opts.gps_every, learner, make_clock(opts), opts.onboard.link_timeout)
