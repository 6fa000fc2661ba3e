"""Ground station service: every tick, the path sample plus the RCT compensation, sent down the link; GPS fixes
arrive up the link (emulated here, at its receiving end). With `--controller pd` the compensation is zero.

Lockstep: before tick k it waits for every GPS fix that could be visible at tick k. With a link delay of L ticks
it may run up to L ticks ahead of the helicopter (conservative lookahead).
"""
from services import graph, parts
from services.clock import to_ns
from services.compose import make_ground
from services.mesh.linkend import LinkEnd
from services.mesh.shell import main_for, recv


async def body(shell):
    opts = shell.opts
    ground = make_ground(opts)
    ref_pub = shell.publisher(graph.REF_SENT)
    up = LinkEnd(shell, "up")
    await shell.start()
    for k in range(0, opts.n_ticks, opts.gps_every):  # the ground samples at the GPS rate
        t = k * opts.dt
        if shell.lockstep:
            await up.wait_visible(k, opts.gps_every, recv)
        else:
            await shell.clock.sleep_until(t)
        up.drain()
        for msg in up.due(k):
            ground.on_gps(msg)
        ref_pub.put(ground.tick(k), to_ns(t) if shell.lockstep else to_ns(shell.clock.now()))
    await up.finish(opts.n_samples, recv)
    extra = {"fixes_used": ground.fixes_used, "link_up": up.receiver.link.stats_dict()}
    if ground.rct is not None:
        extra["rct"] = parts.report(ground.rct)  # the compensator's own report (services.parts)
    shell.done(extra)


def main():
    main_for("ground", __doc__, body)
