"""Ground station service: every ground period, the path sample plus the RCT compensation, sent down the link;
GPS fixes arrive up the link (emulated here, at its receiving end). With `--controller pd` the compensation is zero.

Lockstep: before tick k it waits for every GPS fix that could be visible at tick k. With a link delay of L ticks
it may run up to L ticks ahead of the helicopter (conservative lookahead). Wall clock: it samples at its own
ticks (a tick started a whole period late is a deadline miss), checkpoints the network every CHECKPOINT_S to the
run dir, and a ground respawned by the launcher (--rejoin) restores it and starts at the next sample.
"""
import math

from services import graph, parts
from services.clock import to_ns
from services.ground.checkpoint import CHECKPOINT_S, restore, save, supported
from services.ground.core import make_ground
from services.mesh.linkend import LinkEnd
from services.mesh.shell import main_for, recv


async def body(shell):
    opts = shell.opts
    ground = make_ground(opts)
    shell.track(graph.GPS, ground.rejected)
    ref_pub = shell.publisher(graph.REF_SENT)
    fault_pub = shell.publisher(graph.FAULTS_GROUND, required=False)
    up = LinkEnd(shell, "up")
    est_pub = shell.publisher(graph.DELAY, required=False) if ground.delay_estimates else None
    await shell.start()
    every, dt = opts.gps_every, opts.dt
    k0 = 0
    if shell.args.rejoin:
        k0 = every * math.ceil(max(0.0, shell.clock.now()) / (every * dt) + 1e-9)
        ground.start_at(k0, every)
        restored = restore(shell.args.out, ground)
        shell.put_faults(fault_pub, [_rejoined(k0 * dt, restored)])
    next_checkpoint = k0 * dt + CHECKPOINT_S
    for k in range(k0, opts.n_ticks, every):  # the ground samples at the GPS rate
        t = k * dt
        if shell.lockstep:
            await up.wait_visible(k, every, recv)
        else:
            await shell.clock.sleep_until(t)
            if shell.clock.now() > t + every * dt:
                shell.deadline_misses += 1
        up.drain()
        for msg, t_d_ns in up.due_timed(k):
            ground.on_gps(msg, t_d_ns)
        t_ns = to_ns(t) if shell.lockstep else to_ns(shell.clock.now())
        ref_pub.put(ground.tick(k), t_ns)
        if est_pub is not None and ground.estimate is not None:  # rct-da: the link estimate, once a second
            est_pub.put(ground.estimate, t_ns)
        if ground.faults:
            shell.put_faults(fault_pub, ground.take_faults())
        if not shell.lockstep and supported(ground) and t >= next_checkpoint:
            save(shell.args.out, ground)
            next_checkpoint = t + CHECKPOINT_S
    await up.finish(opts.n_samples, recv)
    extra = {"fixes_used": ground.fixes_used, "link_up": up.receiver.link.stats_dict(), **ground.report()}
    if ground.rct is not None:
        extra["rct"] = parts.report(ground.rct)  # the compensator's own report (services.parts)
    shell.done(extra)


def _rejoined(t: float, restored: bool):
    from services.messages import Fault

    what = "respawned: network restored from its checkpoint" if restored else "respawned: no checkpoint, network new"
    return Fault(stamp_ns=to_ns(t), seq=0, source="ground", what=what)


def main():
    main_for("ground", __doc__, body)
