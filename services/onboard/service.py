"""Onboard service: the helicopter's computer. Per pose: the freshest path received over the down link, the
LQR-PD command (to the plant), and every gps_every ticks a GPS fix (up the link to the ground).

The down link is emulated here, at its receiving end (services/mesh/linkend.py). Lockstep: before tick k it waits
for every path message that could be visible at tick k, i.e. those sent `lookahead` ticks earlier or more.
"""
import os

import numpy as np

from services import graph
from services.compose import make_onboard
from services.mesh.linkend import LinkEnd
from services.mesh.shell import main_for, recv


async def body(shell):
    opts = shell.opts
    onboard = make_onboard(opts)
    cmd_pub = shell.publisher(graph.CMD)
    gps_pub = shell.publisher(graph.GPS_SENT)
    poses = shell.subscribe(graph.POSE)
    down = LinkEnd(shell, "down")
    await shell.start()
    n = opts.n_ticks
    cn = np.empty((n, 2))
    for k in range(n):
        pose = (await recv(poses, f"pose {k}")).msg  # one per tick, in order, in both clocks
        down.drain()
        if shell.lockstep:  # the ground sends a path message every gps_every ticks
            await down.wait_visible(k, opts.gps_every, recv)
        for msg, t_d_ns in down.due_timed(k):
            onboard.on_ref(msg, k, t_d_ns)
        cmd, gps = onboard.tick(k, pose)
        t_ns = pose.stamp_ns if shell.lockstep else round(shell.clock.now() * 1e9)
        cmd_pub.put(cmd, t_ns)
        if gps is not None:
            gps_pub.put(gps, t_ns)
        cn[k] = (onboard.ref.cn_x, onboard.ref.cn_y)
    await down.finish(opts.n_samples, recv)  # the ground sends one per sample
    np.save(os.path.join(shell.args.out, "onboard.npy"), cn)
    shell.done({"refs_used": onboard.refs_used, "link_down": down.receiver.link.stats_dict()})


def main():
    main_for("onboard", __doc__, body)
