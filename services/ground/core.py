"""The ground station's core: the path, the freshest GPS fix received, and (for `rct`) the compensator.

The error fed to the network is measured at the fix's own stamp (path at t_fix minus the fix): over a delayed
link the fix is old, and comparing it with the path *now* would add a spurious lag of delay x speed.
"""
from __future__ import annotations

from services.clock import from_ns, to_ns
from services.messages import Gps, Ref


class GroundCore:
    def __init__(self, path, dt: float, rct=None, clock=None):
        self.path = path
        self.clock = clock  # the ground's clock model (services/link/clock_model.py): its stamps are in it
        self.dt = dt
        self.rct = rct
        self._fix: Gps | None = None
        self._fix_stamp = -1
        self._fresh = False
        self.fixes_used = 0
        self.cn = (0.0, 0.0)
        self.cn_dot = (0.0, 0.0)
        self._seq = 0

    def on_gps(self, msg: Gps, t_rx_ns: int | None = None) -> None:
        """Keep the freshest fix by stamp, so arrival order and duplicates do not change the result."""
        if msg.stamp_ns > self._fix_stamp:
            self._fix, self._fix_stamp, self._fresh = msg, msg.stamp_ns, True

    def tick(self, k: int) -> Ref:
        t = k * self.dt
        (xd, yd, zd), (vxd, vyd, _), (axd, ayd, _) = self.path.sample(t)
        if self.rct is not None and self._fresh and self._fix.comp >= 1.0:
            # Learn only from a fix flown with this ground's compensation as sent: one flown in the onboard's
            # failsafe (comp < 1) says nothing about it, and learning from it would wind the network up.
            fix = self._fix
            (fx, fy, _), (fvx, fvy, _), _ = self.path.sample(from_ns(fix.stamp_ns))
            e = (fx - fix.x, fy - fix.y)
            edot = (fvx - fix.vx, fvy - fix.vy)
            cn, cn_dot = self.rct.step((xd, yd), (vxd, vyd), (axd, ayd), e, edot)
            self.cn = (float(cn[0]), float(cn[1]))
            self.cn_dot = (float(cn_dot[0]), float(cn_dot[1]))
            self.fixes_used += 1
        self._fresh = False
        stamp = to_ns(t) if self.clock is None else self.clock.ground_ns(to_ns(t))
        msg = Ref(stamp_ns=stamp, seq=self._seq, x_d=xd, y_d=yd, z_d=zd, vx_d=vxd, vy_d=vyd,
                  cn_x=self.cn[0], cn_y=self.cn[1], cn_dot_x=self.cn_dot[0], cn_dot_y=self.cn_dot[1])
        self._seq += 1
        return msg
