"""Before take-off (mavlink.mission = "wait"): the vehicle waits at its endpoint for a GCS to upload the mission,
which becomes the flown path (the `waypoints` scenario, <out>/mission.csv). Every service then starts with that
path, so the run's summary, its reference error and the onboard's failsafe mission all are the uploaded one.
"""
from __future__ import annotations

import os
import time

from services.mavlink import key as mavlink_key
from services.mavlink.core import VehicleCore
from services.mavlink.mission import timed, write_csv
from services.mavlink.port import Port
from services.usage import UsageError

MISSION_CSV = "mission.csv"


def receive_mission(cfg, out: str, say=print) -> str:
    """Wait (at most cfg.mission_timeout s) for an accepted upload; returns the CSV's path. No mission in time is
    a UsageError that says why the last upload was refused, if one was."""
    key = mavlink_key.load(out) if cfg.signing else None
    port = Port(cfg.endpoint)
    core = VehicleCore(cfg, key)
    core.mission.accepting = True
    t0 = time.monotonic()
    say(f"  waiting up to {cfg.mission_timeout:g} s for a mission upload at {cfg.endpoint}")
    try:
        while core.mission.mission is None and time.monotonic() - t0 < cfg.mission_timeout:
            core.tick(time.monotonic() - t0)
            for data in port.recv():
                core.feed(data, 0.0, port.datagrams)
            for data in core.wire.take():
                port.send(data)
            time.sleep(0.01)
        for data in core.wire.take():  # the last ACK
            port.send(data)
    finally:
        port.close()
    mission = core.mission.mission
    if mission is None:
        why = f" (the last upload was refused: {core.mission.problem})" if core.mission.problem else ""
        raise UsageError(f"mavlink.mission: no mission that can be flown was uploaded within "
                         f"{cfg.mission_timeout:g} s{why}")
    path = os.path.abspath(os.path.join(out, MISSION_CSV))
    write_csv(path, timed(mission, cfg.speed))
    return path
