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
from services.ground.checkpoint import Saver, restore, supported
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
        shell.put_faults(fault_pub, [_fault(k0 * dt, _rejoined(restore(shell.args.out, ground, shell.run)))])
    saver = Saver(shell.args.out, shell.run, k0 * dt)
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
        if not shell.lockstep and supported(ground):
            problem = saver.due(t, ground)
            if problem:
                shell.put_faults(fault_pub, [_fault(t, problem)])
    await up.finish(opts.n_samples, recv)
    extra = {"fixes_used": ground.fixes_used, "link_up": up.receiver.link.stats_dict(), **ground.report()}
    if ground.rct is not None:
        extra["rct"] = parts.report(ground.rct)  # the compensator's own report (services.parts)
    shell.done(extra)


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
