"""An observer peer of a live run, as any tool with the viewer's credentials could be: it joins through every
service's endpoint (services.mesh.security.join_settings), subscribes to everything of the run and keeps the
onboard's GPS fixes (what it flew: the echoed path stamp) as JSON lines in --fixes, until SIGTERM. SIGSTOP it and
it stops reading, like a hung viewer.

    python tests/helpers/observer.py OUT --fixes FILE
"""
import argparse
import json
import os
import signal
import sys
import time

import zenoh

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))
from services import graph, messages  # noqa: E402
from services.mesh import security  # noqa: E402
from services.mesh.zconfig import build_config  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--fixes", required=True)
    p.add_argument("--wait", type=float, default=30.0)
    a = p.parse_args()
    deadline = time.monotonic() + a.wait
    while True:
        try:
            run, connect, extra = security.join_settings(a.out, "viewer")
            break
        except security.SecurityError:
            if time.monotonic() > deadline:
                sys.exit("observer: no endpoints")
            time.sleep(0.05)
    gps_key = messages.key(run, graph.GPS_SENT)
    fixes = open(a.fixes, "w")

    def seen(sample) -> None:
        if str(sample.key_expr) != gps_key:
            return
        fix = messages.decode("gps", sample.payload.to_bytes())
        fixes.write(json.dumps([fix.stamp_ns, fix.ref_stamp_ns, fix.comp]) + "\n")
        fixes.flush()

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with zenoh.open(build_config([], connect, extra=extra)) as session:
        session.declare_subscriber(messages.key(run, "**"), seen)
        while not stop:
            time.sleep(0.05)


if __name__ == "__main__":
    main()
