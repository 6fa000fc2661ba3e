"""Onboard service: the helicopter's computer. Per pose: the freshest path received over the down link, the
failsafe, the LQR-PD command (to the plant), and every gps_every ticks a GPS fix (up the link to the ground).

The down link is emulated here, at its receiving end (services/mesh/linkend.py). Lockstep: before tick k it waits
for every path message that could be visible at tick k, i.e. those sent `lookahead` ticks earlier or more. Wall
clock: it acts on each pose as it comes; a pose handled after its command was due at the plant is a deadline miss.
Changes of failsafe state go out on air/fault, and so does its watchdog's trip (wall clock: its deadline misses
over the run's budget, services/watchdog.py); at the end the compensation applied per tick goes to the launcher.
"""
import numpy as np

from services import graph
from services.onboard.core import make_onboard
from services.reports import ONBOARD_COLUMNS
from services.mesh.linkend import LinkEnd
from services.mesh.shell import main_for, recv, recv_valid
from services.messages import Pose
from services.watchdog import Watchdog


async def body(shell):
    opts = shell.opts
    onboard = make_onboard(opts)
    shell.track(graph.REF, onboard.rejected)
    cmd_pub = shell.publisher(graph.CMD)
    gps_pub = shell.publisher(graph.GPS_SENT)
    fault_pub = shell.publisher(graph.FAULTS_AIR, required=False)
    poses = shell.subscribe(graph.POSE)
    down = LinkEnd(shell, "down")
    await shell.start()
    n, dt = opts.n_ticks, opts.dt
    due_after = max(opts.actuation_delay, 0.5) * dt  # when the plant flies this tick's command
    cn = np.empty((n, 2))
    watch = None if shell.lockstep else Watchdog(opts.watchdog, n, "onboard")
    for k in range(n):
        pose = (await recv_valid(shell, poses, f"pose {k}", Pose, k)).msg  # one per tick, in order, both clocks
        down.drain()
        if shell.lockstep:  # the ground sends a path message every gps_every ticks
            await down.wait_visible(k, opts.gps_every, recv)
        for msg, t_d_ns in down.due_timed(k):
            onboard.on_ref(msg, k, t_d_ns)
        cmd, gps = onboard.tick(k, pose)
        if shell.lockstep:
            t_ns = pose.stamp_ns
        else:
            now = shell.clock.now()
            t_ns = round(now * 1e9)
            if now > k * dt + due_after:
                shell.deadline_misses += 1
                watch.misses(now, shell.deadline_misses, k + 1)
                if watch.faults:
                    shell.put_faults(fault_pub, watch.take())
        cmd_pub.put(cmd, t_ns)
        if gps is not None:
            gps_pub.put(gps, t_ns)
        if onboard.faults:
            shell.put_faults(fault_pub, onboard.take_faults())
        cn[k] = (onboard.ref.cn_x, onboard.ref.cn_y)
    await down.finish(opts.n_samples, recv)  # the ground sends one per sample
    await shell.report(graph.REPORT_ONBOARD, ONBOARD_COLUMNS, cn)
    shell.done({"refs_used": onboard.refs_used, "stale_refs": onboard.stale,
                "link_down": down.receiver.link.stats_dict()})


def main():
    main_for("onboard", __doc__, body)
