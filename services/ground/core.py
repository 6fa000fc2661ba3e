"""The ground station's core: the path, the freshest GPS fix received, and the compensator (services.parts).

The error fed to the network is measured at the fix's own stamp (path at t_fix minus the fix): over a delayed
link the fix is old, and comparing it with the path *now* would add a spurious lag of delay x speed.

No wind-up: every fix echoes the weight `comp` the onboard gave this ground's compensation. The network learns
only from fixes flown with it as sent (comp = 1). While the ground is blind (the up link silent for
`link_timeout`, or the onboard in its failsafe) the compensation is not checked by anything, so it fades towards
zero (the compensator's `fade`; RCT: rct.forget_tau) instead of being flown stale when the link comes back.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

from services import jit
from services.clock import from_ns, to_ns
from services.link.clock_model import make_clock
from services.messages import Fault, Gps, Ref
from services.rejects import Rejected, check_message

XY = tuple[float, float]  # (north, east)


class PathPoint(NamedTuple):
    """The desired path at time t, horizontal axes only (north x, east y)."""

    t: float  # s, run time
    pos: XY  # m
    vel: XY  # m/s
    acc: XY  # m/s²


class Fix(NamedTuple):
    """A GPS fix as the ground sees it, with what the onboard was flying when it was taken."""

    t: float  # s, run time at which the fix was measured (it is older than `now` by the up-link delay and more)
    pos: XY  # m, measured position
    vel: XY  # m/s, measured velocity
    path: PathPoint  # the desired path at the fix's time t (the error is path.pos - pos, path.vel - vel)
    cn: XY  # m, compensation C_N the onboard applied at t (advanced along Ċ_N since its path message arrived)
    comp: float  # weight the onboard gave the ground's compensation: 1 = as sent (always 1 when the call is made)
    ref_t: Optional[float]  # s, stamp of the path message the onboard was flying at t (None before the first)


def make_ground(opts):
    """The ground of the run (services.options.RunOptions): the standard one flying the options' compensator, or
    the ground the `controller` names when it is a ground of its own (rct-da; services.parts.Ground)."""
    jit.configure(opts)
    if opts.part("compensator").ground:
        return opts.make_part("compensator")
    return GroundCore(opts.path, opts.dt, opts.make_part("compensator"), opts.onboard.link_timeout, make_clock(opts))


def parts_fix(fix: Gps, path) -> Fix:
    """A fix as services.parts.Compensator sees it, with the path at the fix's own stamp."""
    t_fix = from_ns(fix.stamp_ns)
    (fx, fy, _), (fvx, fvy, _), (fax, fay, _) = path.sample(t_fix)
    return Fix(t_fix, (fix.x, fix.y), (fix.vx, fix.vy), PathPoint(t_fix, (fx, fy), (fvx, fvy), (fax, fay)),
               (fix.cn_x, fix.cn_y), fix.comp, from_ns(fix.ref_stamp_ns) if fix.ref_stamp_ns >= 0 else None)


def accept_fix(msg: Gps, rejected: dict) -> bool:
    """A fix a ground may use: a valid Gps with comp in [0, 1]; a refusal is counted in `rejected` by reason."""
    try:
        check_message(msg, Gps)
        if not 0.0 <= msg.comp <= 1.0:
            raise Rejected("out of range", f"comp={msg.comp}")
    except Rejected as exc:  # hostile or broken: counted, never learnt from
        rejected[exc.reason] = rejected.get(exc.reason, 0) + 1
        return False
    return True


class UpLinkWatch:
    """The ground's view of the up link: a gap of `link_timeout` s between fresh fixes is a fault, and so is the
    end of it (Fault messages in `faults`). Shared by every ground core."""

    def __init__(self, link_timeout: float):
        self.link_timeout = link_timeout
        self.faults: list[Fault] = []
        self.silent = False
        self._last_fix_t: float | None = None
        self._seq = 0

    def step(self, t: float, fresh: bool) -> None:
        """At the ground's sample t (s): `fresh` = a new fix arrived since the last sample."""
        if fresh:
            if self.silent:
                self._fault(t, f"back after {t - self._last_fix_t:.2f} s: learning again")
            self._last_fix_t, self.silent = t, False
        elif self._last_fix_t is not None and not self.silent and t - self._last_fix_t > self.link_timeout + 1e-9:
            self.silent = True
            self._fault(t, f"silent for {t - self._last_fix_t:.2f} s: compensation held and fading, not learning")

    def _fault(self, t: float, what: str) -> None:
        self.faults.append(Fault(stamp_ns=to_ns(t), seq=self._seq, source="up link", what=what))
        self._seq += 1

    def take(self) -> list[Fault]:
        out, self.faults = self.faults, []
        return out


class GroundCore:
    """The standard services.parts.Ground. `rct`: any services.parts.Compensator (None = PD). `link_timeout` (s):
    an up-link arrival gap this long is a fault (reported in `faults`). `clock`: the ground's clock model
    (services/link/clock_model.py); the stamps it writes are in it."""

    delay_estimates = False  # it publishes no link estimate (graph.DELAY)
    estimate = None

    def __init__(self, path, dt: float, rct=None, link_timeout: float = 0.5, clock=None):
        self.path = path
        self.clock = clock  # the ground's clock model (services/link/clock_model.py): its stamps are in it
        self.dt = dt
        self.rct = rct
        self.watch = UpLinkWatch(link_timeout)
        self._fix: Gps | None = None
        self._fix_stamp = -1
        self._fresh = False
        self.fixes_used = 0
        self.rejected: dict[str, int] = {}  # reason -> fixes refused (rejects.check_message)
        self.cn = (0.0, 0.0)
        self.cn_dot = (0.0, 0.0)
        self._seq = 0
        self._t_prev = 0.0

    def on_gps(self, msg: Gps, t_rx_ns: int | None = None) -> None:
        """Keep the freshest fix by stamp, so arrival order and duplicates do not change the result."""
        if not accept_fix(msg, self.rejected):
            return
        if msg.stamp_ns > self._fix_stamp:
            self._fix, self._fix_stamp, self._fresh = msg, msg.stamp_ns, True

    def start_at(self, k: int, every: int) -> None:
        """A ground (re)started mid-run: its first sample is tick k, one every `every` ticks (seq = k // every)."""
        self._seq = k // every
        self._t_prev = k * self.dt

    @property
    def blind(self) -> bool:
        """No feedback on this ground's compensation: the up link is silent, or the onboard is not flying it."""
        return self.watch.silent or (self._fix is not None and self._fix.comp < 1.0)

    def tick(self, k: int) -> Ref:
        t = k * self.dt
        self.watch.step(t, self._fresh)
        (xd, yd, zd), (vxd, vyd, _), (axd, ayd, _) = self.path.sample(t)
        if self.rct is not None:
            now = PathPoint(t, (xd, yd), (vxd, vyd), (axd, ayd))
            if self._fresh and self._fix.comp >= 1.0:
                self._learn(now)
            elif self.blind and hasattr(self.rct, "fade"):
                # Nobody checks this compensation: fade it (services.parts.Compensator.fade) rather than fly it
                # stale when the link comes back.
                faded = self.rct.fade(t - self._t_prev, now)
                if faded is not None:
                    self._set(*faded)
        self._t_prev = t
        self._fresh = False
        stamp = to_ns(t) if self.clock is None else self.clock.ground_ns(to_ns(t))
        msg = Ref(stamp_ns=stamp, seq=self._seq, x_d=xd, y_d=yd, z_d=zd, vx_d=vxd, vy_d=vyd,
                  cn_x=self.cn[0], cn_y=self.cn[1], cn_dot_x=self.cn_dot[0], cn_dot_y=self.cn_dot[1])
        self._seq += 1
        return msg

    def _learn(self, now: PathPoint) -> None:
        self._set(*self.rct.step(now, parts_fix(self._fix, self.path)))
        self.fixes_used += 1

    def _set(self, cn, cn_dot) -> None:
        self.cn = (float(cn[0]), float(cn[1]))
        self.cn_dot = (float(cn_dot[0]), float(cn_dot[1]))

    @property
    def faults(self) -> list[Fault]:
        return self.watch.faults

    def take_faults(self) -> list[Fault]:
        return self.watch.take()

    def report(self) -> dict:
        return {}
