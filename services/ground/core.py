"""The ground station's core: the path, the freshest GPS fix received, and the compensator (services.parts).

The error fed to the network is measured at the fix's own stamp (path at t_fix minus the fix): over a delayed
link the fix is old, and comparing it with the path *now* would add a spurious lag of delay x speed.
"""
from __future__ import annotations

from services.clock import from_ns, to_ns
from services.messages import Gps, Ref
from services.parts import Fix, PathPoint


def parts_fix(fix: Gps, path) -> Fix:
    """A fix as services.parts.Compensator sees it, with the path at the fix's own stamp."""
    t_fix = from_ns(fix.stamp_ns)
    (fx, fy, _), (fvx, fvy, _), (fax, fay, _) = path.sample(t_fix)
    return Fix(t_fix, (fix.x, fix.y), (fix.vx, fix.vy), PathPoint(t_fix, (fx, fy), (fvx, fvy), (fax, fay)),
               (fix.cn_x, fix.cn_y), fix.comp, from_ns(fix.ref_stamp_ns) if fix.ref_stamp_ns >= 0 else None)


class GroundCore:
    def __init__(self, path, dt: float, rct=None):  # rct: any services.parts.Compensator (None = PD)
        self.path = path
        self.dt = dt
        self.rct = rct
        self._fix: Gps | None = None
        self._fix_stamp = -1
        self._fresh = False
        self.fixes_used = 0
        self.cn = (0.0, 0.0)
        self.cn_dot = (0.0, 0.0)
        self._seq = 0

    def on_gps(self, msg: Gps) -> None:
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
            cn, cn_dot = self.rct.step(PathPoint(t, (xd, yd), (vxd, vyd), (axd, ayd)), parts_fix(fix, self.path))
            self.cn = (float(cn[0]), float(cn[1]))
            self.cn_dot = (float(cn_dot[0]), float(cn_dot[1]))
            self.fixes_used += 1
        self._fresh = False
        msg = Ref(stamp_ns=to_ns(t), seq=self._seq, x_d=xd, y_d=yd, z_d=zd, vx_d=vxd, vy_d=vyd,
                  cn_x=self.cn[0], cn_y=self.cn[1], cn_dot_x=self.cn_dot[0], cn_dot_y=self.cn_dot[1])
        self._seq += 1
        return msg
