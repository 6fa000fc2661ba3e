"""Ground station service: every ground period, the path sample plus the RCT compensation, sent down the link;
GPS fixes arrive up the link (emulated here, at its receiving end). With `--controller pd` the compensation is zero.

Lockstep: before tick k it waits for every GPS fix that could be visible at tick k. With a link delay of L ticks
it may run up to L ticks ahead of the helicopter (conservative lookahead). Wall clock: it samples at its own
ticks (a tick started a whole period late is a deadline miss), checkpoints the network every CHECKPOINT_S to the
run dir, and a ground respawned by the launcher (--rejoin) restores it and starts at the next sample.
The tick loop is the mesh executor (services/mesh/executor.py) driving services.schedule.GroundNode; this module
adds only what the ground does beyond the schedule.
"""
import math

from services import graph
from services.clock import to_ns
from services.ground.checkpoint import Saver, restore, supported
from services.ground.core import make_ground
from services.mesh.executor import Extras, drive
from services.mesh.shell import main_for
from services.schedule import GroundNode


class GroundExtras(Extras):
    """Wall clock: a respawned ground (--rejoin) restores its checkpoint and starts at the next sample; the network
    is checkpointed every CHECKPOINT_S."""

    def setup(self, shell, node, pubs):
        self.fault_pub = pubs[graph.FAULTS_GROUND]

    def first_tick(self, shell, node):
        every, dt = shell.opts.gps_every, shell.opts.dt
        k0 = 0
        if shell.args.rejoin:
            k0 = every * math.ceil(max(0.0, shell.clock.now()) / (every * dt) + 1e-9)
            node.core.start_at(k0, every)
            restored = restore(shell.args.out, node.core, shell.run)
            shell.put_faults(self.fault_pub, [_fault(k0 * dt, _rejoined(restored))])
        self.saver = Saver(shell.args.out, shell.run, k0 * dt)
        self.saves = not shell.lockstep and supported(node.core)
        return k0

    def after(self, shell, node, k, now, late):
        if self.saves:
            t = k * shell.opts.dt
            problem = self.saver.due(t, node.core)
            if problem:
                shell.put_faults(self.fault_pub, [_fault(t, problem)])


async def body(shell):
    await drive(shell, GroundNode(make_ground(shell.opts), shell.opts), GroundExtras())


def _rejoined(restored: str) -> str:
    if restored == "restored":
        return "respawned: network restored from its checkpoint"
    if restored == "none":
        return "respawned: no checkpoint, network new"
    return f"respawned: checkpoint {restored}; network new"  # "checkpoint rejected: <why>"


def _fault(t: float, what: str):
    from services.messages import Fault

    return Fault(stamp_ns=to_ns(t), seq=0, source="ground", what=what)


def main():
    main_for("ground", __doc__, body)
