"""The onboard service's core: latest reference received, failsafe, controller, GPS reports to the ground."""
from __future__ import annotations

import numpy as np

from services import jit
from services.clock import to_ns
from services.messages import Cmd, Fault, Gps, Pose, Ref
from services.plant.model import world_velocity
from services.rejects import Rejected, check_message
from services.state import state_of

from .controller import OnboardController, Reference
from .failsafe import Failsafe
from .playout import Playout


class OnboardCore:
    """Between path messages (the ground samples every gps_every ticks) the onboard advances the last one along
    its own rates, x_d + v_d tau and C_N + C_N_dot tau, tau = time since it arrived, for at most HOLD_S; it does
    not try to undo the link's delay (that is the paper's experiment). rct-da's path messages carry the time they
    are for (`at_ns`): those are played out at their own time from a buffer (services/onboard/playout.py).

    The mission (`path`) is on board from take-off. When the down link goes silent the failsafe
    (services/onboard/failsafe.py) blends from the ground's messages to the mission on PD alone, and back when they
    resume; `faults` lists each change as a Fault message for the mesh.

    A stale sample is dropped and counted (`rejected["stale"]`), never flown and never taken as the link being
    back: one whose age on arrival exceeds the link's usual age (the least seen so far: a steady delay or clock
    offset is not staleness) by more than HOLD_S, the longest a sample is flown; a preview sample once its own time
    has passed by more than the playout flies its path (PATH_HOLD_S: until then a late preview is still flown, as
    rct-da's are at delays of seconds while its playout delay converges). A ground resumed after a hang sends such
    a backlog (docs/reliability.md)."""

    HOLD_S = 0.5

    def __init__(self, controller: OnboardController, gps_every: int = 1, path=None,
                 link_timeout: float = 0.5, fallback_tau: float = 2.0, sensing=None, mission: bool = False):
        """sensing: real sensors and the state estimate (sensors.Sensing); None = the ideal sensors. mission: fly
        the path on board (`path`) with the ground's C_N added, instead of the path from the link."""
        self.controller = controller
        self.sensing = sensing
        self.gps_every = gps_every
        self.dt = controller.dt
        self.path = path
        self.mission = mission
        self.failsafe = Failsafe(self.dt, link_timeout, fallback_tau)
        self.received = Reference()  # hover at the start point until the first path message arrives
        if path is not None:
            self.received.x_d, self.received.y_d, self.received.z_d = path.sample(0.0)[0]
        self._ref = Reference()  # what is flown at this tick (`ref`)
        self.cn = (0.0, 0.0)  # the compensation flown at this tick (m, x and y)
        self._fused = None  # the steady tick compiled (`fuse`), and its arrays: the last message, the flown ref
        self._rv = np.zeros(9)
        self._fv = np.zeros(9)
        self._fv_fresh = False  # _fv holds this tick's reference, not yet copied into _ref
        self.comp = 1.0  # weight on the ground's messages at this tick (failsafe)
        self.faults: list[Fault] = []
        self._fault_seq = 0
        self._ref_stamp = -1
        self._ref_tick = 0
        self.refs_used = 0
        self.rejected: dict[str, int] = {}  # reason -> path messages refused (rejects.check_message)
        self._cmd_seq = 0
        self._gps_seq = 0
        self.playout = Playout()  # rct-da's preview (path messages with at_ns >= 0)
        self._rx = (-1, -1)  # the last path message to arrive: its stamp and arrival time (ns), echoed in fixes
        self._age_floor: int | None = None  # the least age on arrival (ns) of the paper's path messages so far

    def on_ref(self, msg: Ref, k: int, t_rx_ns: int | None = None, checked: bool = False) -> None:
        """A path message visible at tick k, arrived at t_rx_ns (this clock; default the tick). The freshest by
        sender stamp wins: order of arrival, duplicates and stale copies don't matter. checked: the message comes
        from the link's receiving end, which has judged it with the same check (services/link/delivery.py)."""
        if not checked:
            try:
                check_message(msg, Ref)
            except Rejected as exc:  # hostile or broken: counted, never flown
                self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
                return
        t_rx_ns = round(k * self.dt * 1e9) if t_rx_ns is None else t_rx_ns
        if self._stale(msg, t_rx_ns):
            self.rejected["stale"] = self.rejected.get("stale", 0) + 1
            return
        if t_rx_ns > self._rx[1]:
            self._rx = (msg.stamp_ns, t_rx_ns)
        if msg.at_ns >= 0:
            self.playout.add(msg, t_rx_ns)
        if msg.stamp_ns <= self._ref_stamp:
            return
        self._ref_stamp = msg.stamp_ns
        self._ref_tick = k
        # A previewed sample is data for its own time: the link is judged silent only once the preview runs out.
        self.failsafe.arrived(k if msg.at_ns < 0 else max(k, msg.at_ns // to_ns(self.dt)))
        r = self.received
        r.x_d, r.y_d, r.z_d, r.vx_d, r.vy_d = msg.x_d, msg.y_d, msg.z_d, msg.vx_d, msg.vy_d
        r.cn_x, r.cn_y, r.cn_dot_x, r.cn_dot_y = msg.cn_x, msg.cn_y, msg.cn_dot_x, msg.cn_dot_y
        if self._fused is not None:
            self._rv[:] = (msg.x_d, msg.y_d, msg.z_d, msg.vx_d, msg.vy_d, msg.cn_x, msg.cn_y, msg.cn_dot_x,
                           msg.cn_dot_y)
        self.refs_used += 1

    def fuse(self) -> None:
        """Fly the steady tick as one compiled call where the controller offers one (controller.lqr_pd_tick):
        ideal sensors, the path from the link, no preview due and the failsafe linked. The same bits."""
        fused = getattr(self.controller, "fused", None)
        if fused is None or self.sensing is not None or self.mission:
            return
        self._fused = fused(self.HOLD_S)
        if self._fused is not None:
            r = self.received
            self._rv[:] = (r.x_d, r.y_d, r.z_d, r.vx_d, r.vy_d, r.cn_x, r.cn_y, r.cn_dot_x, r.cn_dot_y)

    @property
    def ref(self) -> Reference:
        """What is flown at this tick."""
        if self._fv_fresh:
            f = self._ref
            (f.x_d, f.y_d, f.z_d, f.vx_d, f.vy_d, f.cn_x, f.cn_y, f.cn_dot_x, f.cn_dot_y) = self._fv.tolist()
            self._fv_fresh = False
        return self._ref

    def _stale(self, msg: Ref, t_rx_ns: int) -> bool:
        if msg.at_ns >= 0:
            return t_rx_ns - msg.at_ns > _PATH_HOLD_NS  # later than the playout would fly it
        age = t_rx_ns - msg.stamp_ns
        if self._age_floor is None or age < self._age_floor:
            self._age_floor = age
        return age - self._age_floor > _HOLD_NS

    @property
    def stale(self) -> int:
        """Path messages dropped as stale."""
        return self.rejected.get("stale", 0)

    def tick(self, k: int, pose: Pose):
        """Command for this tick and, every gps_every ticks, the GPS fix to send down the link (else None)."""
        if self._fused is not None and self.playout.idle and self.failsafe.steady(k):
            return self._tick_fused(k, pose)
        s = state_of(pose)
        tau = min((k - self._ref_tick) * self.dt, self.HOLD_S)
        self._fv_fresh = False
        r, f = self.received, self._ref
        f.x_d, f.y_d, f.z_d = r.x_d + r.vx_d * tau, r.y_d + r.vy_d * tau, r.z_d
        f.vx_d, f.vy_d = r.vx_d, r.vy_d
        f.cn_x, f.cn_y = r.cn_x + r.cn_dot_x * tau, r.cn_y + r.cn_dot_y * tau
        f.cn_dot_x, f.cn_dot_y = r.cn_dot_x, r.cn_dot_y
        ref_stamp = self._ref_stamp
        if self.playout.fill(pose.stamp_ns, f):  # a preview sample is due: fly it at its own time
            ref_stamp = self.playout.current.stamp_ns
        if self.mission:  # the link brings only C_N; the path is the one on board, at this tick
            (f.x_d, f.y_d, f.z_d), (f.vx_d, f.vy_d, _), _ = self.path.sample(k * self.dt)
        w = self.comp = self.failsafe.update(k)
        if w < 1.0:
            self._blend_mission(k * self.dt, w)
        for ev in self.failsafe.take_events() if self.failsafe.events else ():
            self.faults.append(Fault(stamp_ns=to_ns(ev.t), seq=self._fault_seq, source=ev.source, what=ev.what))
            self._fault_seq += 1
        if self.sensing is not None:
            s = self.sensing.state(k, pose)  # fly on the estimate
        lat, lon, col, ped = self.controller.command(s, f)
        if self.sensing is not None:
            self.sensing.commanded(pose.stamp_ns, lat, lon, f.cn_x, f.cn_y)
        cmd = Cmd(stamp_ns=pose.stamp_ns, seq=self._cmd_seq, lat=lat, lon=lon, col=col, ped=ped)
        self._cmd_seq += 1
        self.cn = (f.cn_x, f.cn_y)
        gps = None
        if k % self.gps_every == 0:
            (x, y, z), (vx, vy, vz), age, (cn_x, cn_y) = (
                ((pose.x, pose.y, pose.z), world_velocity(s), 0, (f.cn_x, f.cn_y)) if self.sensing is None
                else self.sensing.fix(pose.stamp_ns))  # the receiver's fix, noisy and late
            gps = self._fix(pose.stamp_ns, x, y, z, vx, vy, vz, cn_x, cn_y, w, ref_stamp, age)
        return cmd, gps

    def _tick_fused(self, k: int, pose: Pose):
        """`tick` when nothing but the path message and the controller acts (see `fuse`): the same results."""
        lat, lon, col, ped, cn_x, cn_y, vn, ve, vd = self._fused(self._rv, self._fv, state_of(pose),
                                                                 k - self._ref_tick)
        self._fv_fresh = True
        self.comp = 1.0
        stamp = pose.stamp_ns
        cmd = Cmd(stamp_ns=stamp, seq=self._cmd_seq, lat=lat, lon=lon, col=col, ped=ped)
        self._cmd_seq += 1
        self.cn = (cn_x, cn_y)
        if k % self.gps_every:
            return cmd, None
        return cmd, self._fix(stamp, pose.x, pose.y, pose.z, vn, ve, vd, cn_x, cn_y, 1.0, self._ref_stamp, 0)

    def _fix(self, stamp, x, y, z, vx, vy, vz, cn_x, cn_y, comp, ref_stamp, age) -> Gps:
        """The GPS report of this tick (both ticks' one definition): the next in sequence, echoing the last path
        message to arrive."""
        gps = Gps(stamp_ns=stamp, seq=self._gps_seq, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz, cn_x=cn_x, cn_y=cn_y,
                  comp=comp, ref_stamp_ns=ref_stamp, rx_ref_stamp_ns=self._rx[0], rx_ref_ns=self._rx[1], age_ns=age)
        self._gps_seq += 1
        return gps

    def _blend_mission(self, t: float, w: float) -> None:
        """Fly w x the ground's reference + (1 - w) x the mission on PD (no compensation)."""
        f = self._ref
        (xm, ym, zm), (vxm, vym, _), _ = self.path.sample(t)
        v = 1.0 - w
        f.x_d, f.y_d, f.z_d = w * f.x_d + v * xm, w * f.y_d + v * ym, w * f.z_d + v * zm
        f.vx_d, f.vy_d = w * f.vx_d + v * vxm, w * f.vy_d + v * vym
        f.cn_x, f.cn_y, f.cn_dot_x, f.cn_dot_y = w * f.cn_x, w * f.cn_y, w * f.cn_dot_x, w * f.cn_dot_y

    def take_faults(self) -> list[Fault]:
        out, self.faults = self.faults, []
        return out


_HOLD_NS, _PATH_HOLD_NS = to_ns(OnboardCore.HOLD_S), to_ns(Playout.PATH_HOLD_S)


def make_onboard(opts) -> OnboardCore:
    """The onboard of the run (services.options.RunOptions), with the controller part the options name."""
    jit.configure(opts)
    controller = opts.make_part("onboard")
    sensing = None
    if not opts.sensors.ideal:
        from .sensors import Sensing

        # The state estimator runs on the built-in controller's linear model.
        sensing = Sensing(opts.sensors, opts.seed, controller.design, opts.dt)
    core = OnboardCore(controller, opts.gps_every, opts.path, opts.onboard.link_timeout, opts.onboard.fallback_tau,
                       sensing, opts.onboard.path == "mission")
    if jit.enabled():
        core.fuse()
    return core
