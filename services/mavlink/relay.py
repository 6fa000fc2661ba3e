"""The ground's seat when a MAVLink GCS flies the aircraft (mavlink.targets = "mavlink", wall clock): it forwards
each position target the gateway took (graph.MAV_TARGET) to the down link as the ground's path message, so the
onboard flies it through the same link end, failsafe and stale checks as a rotorlink ground's. It runs under the
ground's identity (the owner of ground/ref); the gateway owns what came from MAVLink.
"""
import asyncio

from services import graph
from services.clock import to_ns
from services.mesh.shell import main_for
from services.messages import Ref
from services.rejects import Rejected, check_message

POLL_S = 0.002


async def body(shell):
    opts = shell.opts
    targets = shell.node.subscribe(shell.key(graph.MAV_TARGET))
    ref_pub = shell.publisher(graph.REF_SENT)
    plant = shell.node.subscribe(shell.key(graph.ctl("plant")))
    await shell.start()
    seq = 0
    while not any(i.msg.state == "done" for i in plant.drain()) and shell.clock.now() < opts.run_seconds + 5:
        for item in targets.drain():
            try:
                check_message(item.msg, Ref)
            except Rejected as exc:
                shell.rejections.reject(item.key, exc)
                continue
            ref_pub.put(Ref(**{**_fields(item.msg), "seq": seq}), to_ns(shell.clock.now()))
            seq += 1
        await asyncio.sleep(POLL_S)
    shell.done({"forwarded": seq})
    await shell.confirmed()


def _fields(msg) -> dict:
    return {f: getattr(msg, f) for f in msg.__struct_fields__}


def main():
    main_for("ground", __doc__, body)


if __name__ == "__main__":
    main()
