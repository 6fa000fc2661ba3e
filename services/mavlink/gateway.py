"""The MAVLink gateway service (`python -m services.mavlink`, started by the launcher with --mavlink): the aircraft
as a MAVLink 2 vehicle at the [mavlink] endpoint.

A mesh peer with its own identity (graph.MAVLINK): an observer of the pose, the GPS fixes, the path the onboard
receives and every fault key, and the owner of graph.MAV_TARGET, where a GCS's SET_POSITION_TARGET_LOCAL_NED goes
when the onboard flies MAVLink's targets (mavlink.targets = "mavlink"; the ground's seat, relay.py, forwards them).
It is in every service's --expect, so it hears the flight from its first tick; the streams follow the run's time
(services/mavlink/core.py). It ends when the plant is done.
"""
from __future__ import annotations

import asyncio
import time

from services import graph
from services.ground.trajectory import Waypoints
from services.mavlink.core import VehicleCore
from services.mavlink.port import Port, PortError
from services.mavlink import key as mavlink_key
from services.mesh.shell import main_for
from services.messages import Fault, Gps, Pose, Ref
from services.options import OptionError
from services.rejects import Rejected, check_message

POLL_S = 0.005
END_QUIET_S = 2.0  # after the plant's done, how long to keep serving (the last STATUSTEXTs, a GCS's last reads)


def mission_times(path) -> tuple[float, ...]:
    return tuple(path._t) if isinstance(path, Waypoints) else ()


async def body(shell):
    opts = shell.opts
    cfg = opts.mavlink
    key = mavlink_key.load(shell.args.out) if cfg.signing else None
    try:
        port = Port(cfg.endpoint)
    except PortError as exc:
        raise OptionError(str(exc)) from None
    core = VehicleCore(cfg, key, mission_times(opts.path), fix_ms=round(1000 * opts.dt * opts.gps_every),
                       tick_ms=max(1, round(1000 * opts.dt)))
    subs = {suffix: shell.node.subscribe(shell.key(suffix)) for suffix in (graph.POSE, graph.GPS_SENT, graph.REF)}
    faults = [shell.node.subscribe(shell.key(s)) for s in graph.FAULTS]
    plant = shell.node.subscribe(shell.key(graph.ctl("plant")))
    target_pub = shell.publisher(graph.MAV_TARGET, required=False) if cfg.targets == "mavlink" else None
    rejected: dict[str, int] = {}
    shell.track(graph.MAV_TARGET, rejected)  # what a GCS sent that was refused, under the gateway's own key
    t = 0.0
    serve = asyncio.ensure_future(_serve_until_started(shell, core, port))
    try:
        await shell.start()
    finally:
        serve.cancel()
    end_at = None
    loop = asyncio.get_running_loop()
    while end_at is None or loop.time() < end_at:
        # In sim clock one poll can bring seconds of run time: a fix or path message is taken before the poses
        # after its stamp, so each stream is stamped at the run time it belongs to, not at the poll's end.
        fixes = [i.msg for i in subs[graph.GPS_SENT].drain() if _valid(shell, i, Gps)]
        refs = [i.msg for i in subs[graph.REF].drain() if _valid(shell, i, Ref)]
        for item in subs[graph.POSE].drain():
            if _valid(shell, item, Pose):
                stamp = item.msg.stamp_ns
                fixes = _take_until(fixes, stamp, core.on_fix)
                refs = _take_until(refs, stamp, core.on_ref)
                core.on_pose(item.msg)
                t = max(t, stamp * 1e-9)
                core.tick(t)
        for fix in fixes:
            core.on_fix(fix)
        for ref in refs:
            core.on_ref(ref)
        for sub in faults:
            for item in sub.drain():
                if _valid(shell, item, Fault):
                    core.on_fault(item.msg)
        if not shell.lockstep:
            t = max(t, shell.clock.now())
            core.tick(t)
        for data in port.recv():
            core.feed(data, t, port.datagrams, time.monotonic())
        core.check_gcs(time.monotonic())
        for ref in core.take_targets():
            target_pub.put(ref, ref.stamp_ns)
        for data in core.wire.take():
            port.send(data)
        if end_at is None and any(i.msg.state == "done" for i in plant.drain()):
            end_at = loop.time() + END_QUIET_S
        await asyncio.sleep(POLL_S)
    port.close()
    rejected.update(core.rejected())
    shell.done({"mavlink": {"endpoint": cfg.endpoint, "signed": key is not None, "received": core.wire.received,
                            "sent": core.wire.mav.total_packets_sent, "statustexts": core.faults_sent,
                            "gcs": core.gcs_report(), "rejected": dict(rejected)}})
    await shell.confirmed()


def _take_until(msgs: list, stamp_ns: int, take) -> list:
    """Hand `take` the messages (in arrival order) up to the first stamped after stamp_ns; the rest."""
    i = 0
    while i < len(msgs) and msgs[i].stamp_ns <= stamp_ns:
        take(msgs[i])
        i += 1
    return msgs[i:] if i else msgs


async def _serve_until_started(shell, core: VehicleCore, port: Port) -> None:
    """Heartbeats (and answers) while the run gathers at its barrier."""
    while True:
        core.tick(0.0)
        for data in port.recv():
            core.feed(data, 0.0, port.datagrams, time.monotonic())
        for data in core.wire.take():
            port.send(data)
        await asyncio.sleep(0.05)


def _valid(shell, item, cls) -> bool:
    try:
        check_message(item.msg, cls)
        return True
    except Rejected as exc:
        shell.rejections.reject(item.key, exc)
        return False


def main():
    main_for(graph.MAVLINK, __doc__, body)
