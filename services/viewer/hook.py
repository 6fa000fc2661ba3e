"""The launcher's hook for `--live`: start the viewer before the flight and wait until it serves.

The viewer gets its own endpoint (last in the mesh: it connects to every peer, none to it) and is in nobody's
--expect. The launcher starts every flight service but the pace-maker (the plant) while it waits for the viewer's
"serving" status, and the plant after it: the viewer's start-up overlaps theirs, never costs flight time, and the
viewer sees the flight's done statuses however short the run.
"""
from __future__ import annotations

import sys

from services.viewer.service import ME, SERVING

READY_TIMEOUT_S = 30.0


def names(live: str | None) -> list[str]:
    """Extra mesh endpoints for the run: ["viewer"] with --live."""
    return [ME] if live else []


async def start(sup, ctl, live: str, common: list[str], endpoint_args: list[str], on_status,
                meanwhile=lambda: None) -> None:
    """Start the viewer, call `meanwhile()` (the launcher starts the other services there) and return once it
    serves; statuses of others read meanwhile go to `on_status`. Raises RuntimeError when it exits or does not
    serve within READY_TIMEOUT_S."""
    from services.clock import wall_seconds
    from services.mesh.supervisor import tail

    child = sup.start(ME, "services.viewer", ["--live", live, *common, *endpoint_args])
    meanwhile()
    deadline = wall_seconds() + READY_TIMEOUT_S
    while wall_seconds() < deadline:
        item = await ctl.recv_timeout(0.1)
        if item is not None:
            if item.msg.service == ME and item.msg.state == SERVING:
                print(f"live view: {item.msg.message} (Foxglove: open a Foxglove WebSocket connection there; "
                      f"layout docs/foxglove-layout.json)", file=sys.stderr)
                return
            on_status(item.msg)
        if child.proc.poll() is not None:
            raise RuntimeError(f"the viewer (--live {live}) exited before serving:\n{tail(child.err_log)}")
    raise RuntimeError(f"the viewer (--live {live}) did not serve within {READY_TIMEOUT_S:.0f} s")
