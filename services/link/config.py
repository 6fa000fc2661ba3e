"""Configuration of the emulated link: one `LinkConfig` per direction, `LinkPair` for both.

Names and meanings follow `tc qdisc ... netem` where netem has the parameter; times are seconds, percentages are
percent (0..100) as in netem, rate is bits/s. See docs/link.md for the table.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field, fields

DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")
LOSS_MODELS = ("bernoulli", "gemodel")

_PERCENT_FIELDS = (
    "delay_correlation", "loss", "loss_correlation", "ge_p", "ge_r", "ge_1h", "ge_1k",
    "duplicate", "duplicate_correlation", "reorder", "reorder_correlation",
)


def _bad(name: str, value, why: str) -> ValueError:
    return ValueError(f"link config: {name} = {value!r}: {why}")


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _bad(name, value, "must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise _bad(name, value, "must be finite")
    return value


def _integer(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _bad(name, value, "must be an integer")
    return int(value)


@dataclass(frozen=True)
class LinkConfig:
    """One direction of the link. Defaults are netem's (a perfect link with a 1000-packet queue)."""

    delay: float = 0.0  # s, fixed latency (netem `delay TIME`)
    jitter: float = 0.0  # s (netem `delay TIME JITTER`)
    delay_correlation: float = 0.0  # % (netem `delay TIME JITTER CORR`)
    distribution: str = "uniform"  # netem `distribution`; uniform = delay +- jitter
    loss: float = 0.0  # % (netem `loss random PERCENT`), bernoulli model only
    loss_correlation: float = 0.0  # %
    loss_model: str = "bernoulli"  # or "gemodel" (netem `loss gemodel p r 1-h 1-k`)
    ge_p: float = 0.0  # % good -> bad transition probability
    ge_r: float | None = None  # % bad -> good; None = netem default 100 - ge_p
    ge_1h: float = 100.0  # % loss probability in the bad state
    ge_1k: float = 0.0  # % loss probability in the good state
    duplicate: float = 0.0  # %
    duplicate_correlation: float = 0.0  # %
    reorder: float = 0.0  # % of packets sent at once (netem `reorder PERCENT CORR gap N`)
    reorder_correlation: float = 0.0  # %
    gap: int = 0  # netem `gap`; 0 with reorder > 0 means 1, as tc sets it
    fifo: bool = False  # True: never deliver before the previous delivery (jitter cannot reorder)
    rate: float = 0.0  # bits/s, 0 = unlimited
    limit: int = 1000  # packets waiting in the link; a message arriving to a full link is dropped
    overhead: int = 0  # bytes added to every message for the rate computation (netem `rate ... PACKETOVERHEAD`)
    outages: tuple[tuple[float, float], ...] = field(default_factory=tuple)  # [t1, t2) windows, s

    def __post_init__(self):
        for name in ("delay", "jitter", "rate"):
            if _number(name, getattr(self, name)) < 0:
                raise _bad(name, getattr(self, name), "must be >= 0")
        if self.ge_r is None:
            object.__setattr__(self, "ge_r", 100.0 - _number("ge_p", self.ge_p))
        for name in _PERCENT_FIELDS:
            value = _number(name, getattr(self, name))
            if not 0.0 <= value <= 100.0:
                raise _bad(name, getattr(self, name), "must be a percentage in 0..100")
        if self.distribution not in DISTRIBUTIONS:
            raise _bad("distribution", self.distribution, f"must be one of {', '.join(DISTRIBUTIONS)}")
        if self.loss_model not in LOSS_MODELS:
            raise _bad("loss_model", self.loss_model, f"must be one of {', '.join(LOSS_MODELS)}")
        if self.loss_model == "gemodel":
            for name in ("loss", "loss_correlation"):
                if getattr(self, name) != 0:
                    raise _bad(name, getattr(self, name), "is for loss_model 'bernoulli'; gemodel uses ge_*")
        elif self.ge_p != 0:
            raise _bad("ge_p", self.ge_p, "needs loss_model = 'gemodel'")
        if _integer("gap", self.gap) < 0:
            raise _bad("gap", self.gap, "must be >= 0")
        if _integer("limit", self.limit) < 1:
            raise _bad("limit", self.limit, "must be >= 1")
        if _integer("overhead", self.overhead) < 0:
            raise _bad("overhead", self.overhead, "must be >= 0")
        if not isinstance(self.fifo, bool):
            raise _bad("fifo", self.fifo, "must be true or false")
        if self.reorder > 0 and self.delay == 0:
            # Same rule as tc: reordering sends some packets at once, which needs the others to be delayed.
            raise _bad("reorder", self.reorder, "needs delay > 0")
        if self.reorder > 0 and self.fifo:
            raise _bad("fifo", self.fifo, "cannot be combined with reorder > 0")
        object.__setattr__(self, "outages", _outages(self.outages))
        # Store plain Python numbers (numpy scalars from callers would leak into to_dict and TOML).
        for name in ("delay", "jitter", "rate") + _PERCENT_FIELDS:
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("gap", "limit", "overhead"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @classmethod
    def from_dict(cls, d: dict) -> LinkConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"link config: unknown key(s) {', '.join(map(repr, unknown))}")
        return cls(**d)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["outages"] = [list(w) for w in self.outages]
        return d


def _outages(value) -> tuple[tuple[float, float], ...]:
    try:
        windows = [tuple(w) for w in value]
    except TypeError:
        raise _bad("outages", value, "must be a list of [t1, t2] windows") from None
    out = []
    for w in windows:
        if len(w) != 2:
            raise _bad("outages", w, "each window must be [t1, t2]")
        t1, t2 = _number("outages", w[0]), _number("outages", w[1])
        if t2 <= t1:
            raise _bad("outages", w, "needs t2 > t1")
        out.append((t1, t2))
    return tuple(out)


CLOCK_FIELDS = ("clock_offset", "clock_drift_ppm")


@dataclass(frozen=True)
class LinkPair:
    """Both directions: `up` = helicopter -> ground, `down` = ground -> helicopter; and the two hosts' clocks:
    clock_offset (s) and clock_drift_ppm of the ground's clock against the helicopter's (link/clock_model.py)."""

    up: LinkConfig = field(default_factory=LinkConfig)
    down: LinkConfig = field(default_factory=LinkConfig)
    clock_offset: float = 0.0  # s, the ground's clock minus the helicopter's at t = 0
    clock_drift_ppm: float = 0.0  # how fast the ground's clock runs against the helicopter's, in parts per million

    def __post_init__(self):
        from .clock_model import ClockModel

        ClockModel(self.clock_offset, self.clock_drift_ppm)  # validates, naming the field
        for name in CLOCK_FIELDS:
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def from_dict(cls, d: dict) -> LinkPair:
        """{"up": {...}, "down": {...}, key: value, ...}: top-level keys apply to both, per-direction ones win;
        clock_offset and clock_drift_ppm are the pair's own."""
        clock = {k: d[k] for k in CLOCK_FIELDS if k in d}
        common = {k: v for k, v in d.items() if k not in ("up", "down") + CLOCK_FIELDS}
        out = {}
        for direction in ("up", "down"):
            sub = d.get(direction, {})
            if not isinstance(sub, dict):
                raise _bad(direction, sub, "must be a table of link parameters")
            try:
                out[direction] = LinkConfig.from_dict({**common, **sub})
            except ValueError as exc:
                raise ValueError(f"{direction}: {exc}") from None
        return cls(**out, **clock)

    def to_dict(self) -> dict:
        return {"up": self.up.to_dict(), "down": self.down.to_dict(),
                **{name: getattr(self, name) for name in CLOCK_FIELDS}}
