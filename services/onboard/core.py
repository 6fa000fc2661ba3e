"""The onboard service's core: latest reference received, controller, GPS reports to the ground."""
from __future__ import annotations

from services.clock import to_ns
from services.messages import Cmd, Gps, Pose, Ref
from services.plant.model import world_velocity

from .controller import OnboardController, Reference


class OnboardCore:
    def __init__(self, controller: OnboardController, gps_every: int = 1):
        self.controller = controller
        self.gps_every = gps_every
        self.ref = Reference()  # hover at the start point until the first path message arrives
        self._ref_stamp = -1
        self.refs_used = 0
        self._cmd_seq = 0
        self._gps_seq = 0

    def on_ref(self, msg: Ref) -> None:
        """Keep the freshest reference by sender stamp: order of arrival, duplicates and stale copies don't matter."""
        if msg.stamp_ns <= self._ref_stamp:
            return
        self._ref_stamp = msg.stamp_ns
        r = self.ref
        r.x_d, r.y_d, r.z_d, r.vx_d, r.vy_d = msg.x_d, msg.y_d, msg.z_d, msg.vx_d, msg.vy_d
        r.cn_x, r.cn_y, r.cn_dot_x, r.cn_dot_y = msg.cn_x, msg.cn_y, msg.cn_dot_x, msg.cn_dot_y
        self.refs_used += 1

    def tick(self, k: int, pose: Pose):
        """Command for this tick and, every gps_every ticks, the GPS fix to send down the link (else None)."""
        s = (pose.x, pose.y, pose.z, pose.u, pose.v, pose.w, pose.phi, pose.theta, pose.psi, pose.p, pose.q, pose.r)
        lat, lon, col, ped = self.controller.command(s, self.ref)
        cmd = Cmd(stamp_ns=pose.stamp_ns, seq=self._cmd_seq, lat=lat, lon=lon, col=col, ped=ped)
        self._cmd_seq += 1
        gps = None
        if k % self.gps_every == 0:
            vx, vy, vz = world_velocity(s)
            gps = Gps(stamp_ns=pose.stamp_ns, seq=self._gps_seq, x=pose.x, y=pose.y, z=pose.z, vx=vx, vy=vy, vz=vz)
            self._gps_seq += 1
        return cmd, gps
