"""The onboard service's core: latest reference received, controller, GPS reports to the ground."""
from __future__ import annotations

from services.messages import Cmd, Gps, Pose, Ref
from services.plant.model import world_velocity

from .controller import OnboardController, Reference
from .playout import Playout


class OnboardCore:
    """Between path messages (the ground samples every gps_every ticks) the onboard advances the last one along
    its own rates, x_d + v_d tau and C_N + C_N_dot tau, tau = time since it arrived, for at most HOLD_S; it does
    not try to undo the link's delay (that is the paper's experiment)."""

    HOLD_S = 0.5

    def __init__(self, controller: OnboardController, gps_every: int = 1, sensing=None):
        """sensing: real sensors and the state estimate (sensors.Sensing); None = the ideal sensors."""
        self.controller = controller
        self.sensing = sensing
        self.gps_every = gps_every
        self.dt = controller.dt
        self.received = Reference()  # hover at the start point until the first path message arrives
        self.ref = Reference()  # what is flown at this tick
        self._ref_stamp = -1
        self._ref_tick = 0
        self.refs_used = 0
        self._cmd_seq = 0
        self._gps_seq = 0
        self.playout = Playout()  # rct-da's preview (path messages with at_ns >= 0)
        self._rx = (-1, -1)  # the last path message to arrive: its stamp and arrival time (ns), echoed in fixes

    def on_ref(self, msg: Ref, k: int, t_rx_ns: int | None = None) -> None:
        """A path message visible at tick k, arrived at t_rx_ns (this clock; default the tick). The freshest by
        sender stamp wins: order of arrival, duplicates and stale copies don't matter."""
        t_rx_ns = round(k * self.dt * 1e9) if t_rx_ns is None else t_rx_ns
        if t_rx_ns > self._rx[1]:
            self._rx = (msg.stamp_ns, t_rx_ns)
        if msg.at_ns >= 0:
            self.playout.add(msg, t_rx_ns)
        if msg.stamp_ns <= self._ref_stamp:
            return
        self._ref_stamp = msg.stamp_ns
        self._ref_tick = k
        r = self.received
        r.x_d, r.y_d, r.z_d, r.vx_d, r.vy_d = msg.x_d, msg.y_d, msg.z_d, msg.vx_d, msg.vy_d
        r.cn_x, r.cn_y, r.cn_dot_x, r.cn_dot_y = msg.cn_x, msg.cn_y, msg.cn_dot_x, msg.cn_dot_y
        self.refs_used += 1

    def tick(self, k: int, pose: Pose):
        """Command for this tick and, every gps_every ticks, the GPS fix to send down the link (else None)."""
        s = (pose.x, pose.y, pose.z, pose.u, pose.v, pose.w, pose.phi, pose.theta, pose.psi, pose.p, pose.q, pose.r)
        tau = min((k - self._ref_tick) * self.dt, self.HOLD_S)
        r, f = self.received, self.ref
        f.x_d, f.y_d, f.z_d = r.x_d + r.vx_d * tau, r.y_d + r.vy_d * tau, r.z_d
        f.vx_d, f.vy_d = r.vx_d, r.vy_d
        f.cn_x, f.cn_y = r.cn_x + r.cn_dot_x * tau, r.cn_y + r.cn_dot_y * tau
        f.cn_dot_x, f.cn_dot_y = r.cn_dot_x, r.cn_dot_y
        ref_stamp = self._ref_stamp
        if self.playout.fill(pose.stamp_ns, f):  # a preview sample is due: fly it at its own time
            ref_stamp = self.playout.current.stamp_ns
        if self.sensing is not None:
            s = self.sensing.state(k, pose)  # fly on the estimate
        lat, lon, col, ped = self.controller.command(s, f)
        if self.sensing is not None:
            self.sensing.commanded(pose.stamp_ns, lat, lon, f.cn_x, f.cn_y)
        cmd = Cmd(stamp_ns=pose.stamp_ns, seq=self._cmd_seq, lat=lat, lon=lon, col=col, ped=ped)
        self._cmd_seq += 1
        gps = None
        if k % self.gps_every == 0:
            (x, y, z), (vx, vy, vz), age, (cn_x, cn_y) = (
                ((pose.x, pose.y, pose.z), world_velocity(s), 0, (f.cn_x, f.cn_y)) if self.sensing is None
                else self.sensing.fix(pose.stamp_ns))  # the receiver's fix, noisy and late
            gps = Gps(stamp_ns=pose.stamp_ns, seq=self._gps_seq, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz,
                      cn_x=cn_x, cn_y=cn_y, comp=1.0, ref_stamp_ns=ref_stamp,
                      rx_ref_stamp_ns=self._rx[0], rx_ref_ns=self._rx[1], age_ns=age)
            self._gps_seq += 1
        return cmd, gps
