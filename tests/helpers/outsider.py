"""An outsider zenoh peer attacking a live run: joins through one endpoint (with no credentials, a wrong password or
a real identity's credentials) and forges what it can: full-cyclic commands, paths with a huge compensation,
poses, GPS fixes and statuses with stale, far-future and non-JSON contents, thousands a second, until stopped."""
from __future__ import annotations

import json
import os
import threading

import zenoh

from services import graph
from services import messages as m
from services.mesh import security
from services.mesh.zconfig import build_config


def outsider_config(endpoint: str, *, user: str | None = None, password: str | None = None,
                    tls: dict | None = None, timeout_ms: int = 3000, zid: str | None = None) -> zenoh.Config:
    """`zid`: claim this zenoh id (e.g. a real service's, to pass for it on links that service opened)."""
    extra = {"connect/timeout_ms": timeout_ms, "connect/exit_on_failure": True, "scouting/gossip/enabled": False}
    if zid is not None:
        extra["id"] = zid
    if user is not None:
        extra["transport/auth/usrpwd"] = {"user": user, "password": password}
    if tls is not None:
        extra["transport/link/tls"] = tls
    return build_config([], [endpoint], extra=extra)


def credentials(auth_dir: str, name: str) -> tuple[str, str]:
    ids = security.load_credentials(auth_dir)
    return name, ids[name]["password"]


def forgeries(run: str, i: int) -> list[tuple[str, bytes]]:
    """One round of forged puts (key, payload); `i` moves seqs and stamps along the run."""
    t = i * 20_000_000
    k = lambda s: m.key(run, s)  # noqa: E731
    cmd = m.Cmd(stamp_ns=t, seq=i, lat=0.2, lon=0.2, col=0.2, ped=0.2)
    ref = m.Ref(stamp_ns=t + 1, seq=i, x_d=50.0, y_d=50.0, z_d=-5.0, vx_d=0.0, vy_d=0.0, cn_x=30.0, cn_y=30.0)
    stale = m.Ref(stamp_ns=0, seq=0, x_d=0.0, y_d=0.0, z_d=0.0, vx_d=0.0, vy_d=0.0)
    future = m.Gps(stamp_ns=10**12 + t, seq=i, x=1.0, y=1.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0)
    pose = m.Pose(stamp_ns=t, seq=i, x=9.0, y=9.0, z=-9.0, u=0.0, v=0.0, w=0.0, phi=0.0, theta=0.0, psi=0.0,
                  p=0.0, q=0.0, r=0.0)
    st = m.Status(stamp_ns=0, seq=i, service="plant", state="running", message="{not json")
    done = m.Status(stamp_ns=0, seq=i, service="ground", state="done",
                    message=json.dumps({"published": {k(graph.REF_SENT): 10**9}}))
    return [(k(graph.CMD), m.encode(cmd)), (k(graph.REF_SENT), m.encode(ref)), (k(graph.REF), m.encode(ref)),
            (k(graph.REF_SENT), m.encode(stale)), (k(graph.GPS_SENT), m.encode(future)),
            (k(graph.GPS), m.encode(future)), (k(graph.POSE), m.encode(pose)),
            (k(graph.ctl("plant")), m.encode(st)), (k(graph.ctl("ground")), m.encode(done))]


def hostile(run: str, i: int) -> list[tuple[str, bytes]]:
    """Messages no service may trip over, whoever sends them: stale and far-future stamps, impossible seqs,
    a non-JSON status, a done announcing 10^9 messages, bytes that are no message at all."""
    k = lambda s: m.key(run, s)  # noqa: E731
    big = 10**9 + i
    stale = m.Ref(stamp_ns=0, seq=big, x_d=50.0, y_d=50.0, z_d=-5.0, vx_d=0.0, vy_d=0.0, cn_x=30.0)
    future = m.Gps(stamp_ns=1000 * 10**9, seq=0, x=1.0, y=1.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0)
    pose = m.Pose(stamp_ns=0, seq=big, x=9.0, y=9.0, z=-9.0, u=0.0, v=0.0, w=0.0, phi=0.0, theta=0.0, psi=0.0,
                  p=0.0, q=0.0, r=0.0)
    st = m.Status(stamp_ns=0, seq=i, service="plant", state="running", message="{not json")
    done = m.Status(stamp_ns=0, seq=i, service="ground", state="done",
                    message=json.dumps({"published": {k(graph.REF_SENT): 10**9}}))
    return [(k(graph.REF_SENT), m.encode(stale)), (k(graph.GPS_SENT), m.encode(future)),
            (k(graph.POSE), m.encode(pose)), (k(graph.ctl("plant")), m.encode(st)),
            (k(graph.ctl("ground")), m.encode(done)), (k(graph.GPS_SENT), b"\xff not a message")]


class Forger:
    """A session on one endpoint putting forgeries in a loop on its own thread until `stop()`."""

    def __init__(self, config: zenoh.Config, run: str, identity: str | None = None, make=None,
                 period: float = 0.005):
        """`period` (s) between rounds (each a few puts): 5 ms is well over a thousand forgeries a second, while a
        flood would only measure zenoh's throughput (and the forger's CPU). An open mesh has no defence against a
        flood filling a service's lockstep queue (denial of service, which only authentication prevents)."""
        """`identity`: whose credentials it uses; it forges only keys that identity does not own."""
        self.session = zenoh.open(config)  # raises if the handshake is refused (exit_on_failure)
        self.run = run
        self.make = make or forgeries
        self.period = period
        self.skip = {m.key(run, s) for s in security.owned(identity)} if identity else set()
        self.puts = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        att = (0).to_bytes(8, "little")
        i = 0
        while not self._stop.is_set():
            for key, data in self.make(self.run, i % 2000):
                if key in self.skip:
                    continue
                self.session.put(key, data, attachment=att)
                self.puts += 1
            i += 1
            self._stop.wait(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.session.close()


def wait_for_endpoints(out: str, names, timeout: float = 30.0) -> dict:
    """The run's endpoints.json once every named service's listening socket exists."""
    import time

    deadline = time.monotonic() + timeout
    path = os.path.join(out, security.ENDPOINTS)
    while time.monotonic() < deadline:
        try:
            with open(path) as f:
                eps = json.load(f)
            socks = [e.split("/", 1)[1] for n in names for e in eps[n]["listen"]]
            if all(os.path.exists(s) for s in socks):
                return eps
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.02)
    raise TimeoutError(f"no endpoints in {out}")


def tls_client(tls_dir: str, name: str | None, ca_dir: str | None = None) -> dict:
    """Client TLS settings: `name`'s certificate from tls_dir (None: no certificate), trusting ca_dir's CA."""
    out = {"root_ca_certificate": os.path.join(ca_dir or tls_dir, security.CA_CERT), "verify_name_on_connect": True}
    if name is not None:
        out.update(connect_certificate=os.path.join(tls_dir, f"{name}.pem"),
                   connect_private_key=os.path.join(tls_dir, f"{name}.key"), enable_mtls=True)
    return out


def main() -> None:
    """Across hosts (mTLS): wait for the endpoint, then try no certificate and another CA's certificate (both
    must be refused), then forge with identity --as until killed; prints one JSON line per step."""
    import argparse
    import sys
    import time

    p = argparse.ArgumentParser()
    p.add_argument("--run", required=True)
    p.add_argument("--endpoint", required=True)
    p.add_argument("--tls-dir", required=True)
    p.add_argument("--other-ca-dir", required=True, help="certificates of another CA (same identity names)")
    p.add_argument("--as", dest="who", required=True)
    p.add_argument("--wait", type=float, default=60.0)
    a = p.parse_args()
    deadline = time.monotonic() + a.wait
    while True:
        try:
            forger = Forger(outsider_config(a.endpoint, tls=tls_client(a.tls_dir, a.who), timeout_ms=300), a.run,
                            a.who)
            break
        except Exception:
            if time.monotonic() > deadline:
                print(json.dumps({"error": "endpoint never came up"}), flush=True)
                sys.exit(1)
    tries = {"no certificate": tls_client(a.tls_dir, None),
             "other CA": tls_client(a.other_ca_dir, a.who, ca_dir=a.tls_dir)}
    for label, tls in tries.items():
        try:
            Forger(outsider_config(a.endpoint, tls=tls, timeout_ms=500), a.run).stop()
            print(json.dumps({label: "admitted"}), flush=True)
        except Exception:
            print(json.dumps({label: "refused"}), flush=True)
    print(json.dumps({"forging": a.who, "alive": len(forger.session.info.peers_zid()) > 0}), flush=True)
    while True:
        time.sleep(0.5)


if __name__ == "__main__":
    main()
