"""One-hop latency between two processes over the mesh plumbing (ping-pong, wall clock). Prints figures only.

Modes (both processes use the same one): bridge = deque (services.mesh.Node: wake the loop only when the
consumer waits) | naive (call_soon_threadsafe(queue.put_nowait) per sample) | blocking (zenoh FifoChannel
recv() in a plain loop, no asyncio: the floor), each with transport lowlatency on and off.
`--in-process`: instead, the round trip between two services composed in one process on one session (local
delivery, one event loop), with a session each in one process, and between two processes.
Usage: python bench/bench_hop.py [-n ROUND_TRIPS] [--in-process]
"""
from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import zenoh  # noqa: E402

from services import messages as m  # noqa: E402
from services.mesh import Node, build_config  # noqa: E402
from services.mesh.node import Received  # noqa: E402

RUN = "bench"
PING, PONG = m.key(RUN, "heli/pose"), m.key(RUN, "heli/cmd")
_T = struct.Struct("<q")


def pose(seq):
    return m.Pose(stamp_ns=seq, seq=seq, x=1.0, y=2.0, z=-3.0, u=0.1, v=0.2, w=0.3, phi=0.01, theta=0.02,
                  psi=0.03, p=0.0, q=0.0, r=0.0)


def reply(seq):
    return m.Cmd(stamp_ns=seq, seq=seq, lat=0.01, lon=0.02, col=0.3, ped=0.0)


class NaiveSub:
    """The platform notes' bridge: one call_soon_threadsafe per sample into an asyncio.Queue."""

    def __init__(self, node: Node, key_expr: str):
        self._loop = asyncio.get_running_loop()
        self._q: asyncio.Queue = asyncio.Queue()
        self._z = node.session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, s):
        key = str(s.key_expr)
        raw = s.payload.to_bytes()
        msg = m.decode(m.kind_for_key(key), raw)
        item = Received(key, msg, _T.unpack(s.attachment.to_bytes())[0], raw)
        self._loop.call_soon_threadsafe(self._q.put_nowait, item)

    async def recv(self):
        return await self._q.get()


async def async_side(role: str, bridge: str, cfg: zenoh.Config, n: int, out: list, burst: int = 1):
    async with Node(cfg, name=role) as node:
        pub = node.publisher(PING if role == "ping" else PONG)
        sub_key = PONG if role == "ping" else PING
        sub = NaiveSub(node, sub_key) if bridge == "naive" else node.subscribe(sub_key)
        await node.barrier(RUN, role, ["ping", "pong"], 10, publishers=[pub])
        if role == "pong":
            for _ in range(n):
                item = await sub.recv()
                pub.put(reply(item.msg.seq), item.t_ns)
            await asyncio.sleep(0.2)
            return
        for first in range(0, n, burst):  # burst > 1: K puts then K replies, time per message
            t0 = time.perf_counter_ns()
            for seq in range(first, first + burst):
                pub.put(pose(seq), t0)
            for seq in range(first, first + burst):
                item = await sub.recv()
                assert item.msg.seq == seq
            out.append((time.perf_counter_ns() - t0) // burst)


def blocking_side(role: str, cfg: zenoh.Config, n: int, out: list):
    with zenoh.open(cfg) as s:
        pub = s.declare_publisher(PING if role == "ping" else PONG, congestion_control=zenoh.CongestionControl.BLOCK,
                                  express=True)
        sub = s.declare_subscriber(PONG if role == "ping" else PING)  # FifoChannel
        while not pub.matching_status.matching:
            time.sleep(0.001)
        time.sleep(0.3)  # crude handshake; both sides match before the first ping
        if role == "pong":
            for _ in range(n):
                smp = sub.recv()
                seq = m.decode("pose", smp.payload.to_bytes()).seq
                pub.put(m.encode(reply(seq)), attachment=smp.attachment)
            time.sleep(0.2)
            return
        for seq in range(n):
            t0 = time.perf_counter_ns()
            pub.put(m.encode(pose(seq)), attachment=_T.pack(t0))
            smp = sub.recv()
            out.append(time.perf_counter_ns() - t0)
            assert m.decode("cmd", smp.payload.to_bytes()).seq == seq


def side(role, bridge, lowlatency, listen, connect, n, burst=1):
    cfg = build_config(listen, connect, lowlatency=lowlatency)
    out: list[int] = []
    if bridge == "blocking":
        blocking_side(role, cfg, n, out)
    else:
        asyncio.run(async_side(role, bridge, cfg, n, out, burst))
    return out


def measure(bridge: str, lowlatency: bool, n: int, burst: int = 1) -> list[int]:
    d = tempfile.mkdtemp(prefix="rlb-", dir="/tmp")
    a, b = f"unixsock-stream/{d}/ping.sock", f"unixsock-stream/{d}/pong.sock"
    child = subprocess.Popen([sys.executable, __file__, "--role", "pong", "--bridge", bridge, "-n", str(n),
                              "--lowlatency", str(int(lowlatency)), "--listen", b, "--connect", a])
    try:
        return side("ping", bridge, lowlatency, [a], [], n, burst)
    finally:
        try:
            child.wait(timeout=10)
        finally:
            child.kill()
            child.wait()
            shutil.rmtree(d, ignore_errors=True)


def one_session(n: int) -> list[int]:
    """Ping-pong inside one process on one session and one event loop (composed services, docs/mesh.md): each put
    is delivered to the other task's subscription inside the put (Node.subscribe(direct=True))."""
    async def run():
        async with Node(build_config([], []), name="both") as node:
            pub_ping, pub_pong = node.publisher(PING), node.publisher(PONG)
            sub_ping, sub_pong = node.subscribe(PING, direct=True), node.subscribe(PONG, direct=True)

            async def pong():
                for _ in range(n):
                    item = await sub_ping.recv()
                    pub_pong.put(reply(item.msg.seq), item.t_ns)

            task = asyncio.ensure_future(pong())
            out = []
            for seq in range(n):
                t0 = time.perf_counter_ns()
                pub_ping.put(pose(seq), t0)
                assert (await sub_pong.recv()).msg.seq == seq
                out.append(time.perf_counter_ns() - t0)
            await task
            return out

    return asyncio.run(run())


def two_sessions(n: int) -> list[int]:
    """Ping-pong inside one process between two sessions (one per identity) on a unix socket, a thread each with
    blocking reads: what composing without sharing a session would give."""
    import threading

    d = tempfile.mkdtemp(prefix="rlb-", dir="/tmp")
    a, b = f"unixsock-stream/{d}/ping.sock", f"unixsock-stream/{d}/pong.sock"
    out: list[int] = []
    th = threading.Thread(target=blocking_side, args=("pong", build_config([b], [a]), n, []))
    th.start()
    try:
        blocking_side("ping", build_config([a], []), n, out)
    finally:
        th.join(10)
        shutil.rmtree(d, ignore_errors=True)
    return out


class _Bytes:
    def __init__(self, b):
        self.b = b

    def to_bytes(self):
        return self.b


class _Sample:
    def __init__(self, key, raw, t):
        self.key_expr, self.payload, self.attachment = key, _Bytes(raw), _Bytes(_T.pack(t))


def bridge_only(bridge: str, n: int) -> tuple[float, int]:
    """In-process cost of the bridge: a thread feeds n samples as fast as it can; us per sample, wake-ups."""
    import threading
    from services.mesh.node import Node, Subscription

    class _Stub:
        def _bad(self, *a):
            raise AssertionError(a)

        _callback_error = _bad
        _convert = Node._convert

    async def run():
        stub = _Stub()
        stub._loop = asyncio.get_running_loop()
        stub._kinds = {}  # Node's cache of key -> message kind
        if bridge == "deque":
            sub = Subscription(stub, PING, True)
            feed = sub._on_sample
        else:
            sub = NaiveSub.__new__(NaiveSub)
            sub._loop, sub._q = stub._loop, asyncio.Queue()
            feed = sub._on_sample
        samples = [_Sample(PING, m.encode(pose(i)), i) for i in range(n)]
        th = threading.Thread(target=lambda: [feed(x) for x in samples])
        t0 = time.perf_counter()
        th.start()
        for _ in range(n):
            await sub.recv()
        dt = time.perf_counter() - t0
        th.join()
        return dt / n * 1e6, getattr(sub, "wakeups", n)

    return asyncio.run(run())


def main():
    p = argparse.ArgumentParser()
    p.add_argument("-n", type=int, default=4000)
    p.add_argument("--role")
    p.add_argument("--bridge", default="deque")
    p.add_argument("--lowlatency", type=int, default=1)
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--in-process", action="store_true",
                   help="instead: inside one process, one session against two, against two processes")
    a = p.parse_args()
    if a.role:
        side(a.role, a.bridge, bool(a.lowlatency), a.listen, a.connect, a.n)
        return
    if a.in_process:
        in_process(a.n, a.repeat)
        return
    warm = a.n // 10
    print(f"ping-pong between two processes, unix sockets, Pose/Cmd JSON ({len(m.encode(pose(0)))} B), "
          f"{a.n} round trips after {warm} warm-up, best of {a.repeat} interleaved runs, {os.cpu_count()} CPUs, "
          f"load avg {os.getloadavg()[0]:.1f}")
    modes = [(b, ll) for ll in (True, False) for b in ("blocking", "naive", "deque")]
    res: dict = {md: [] for md in modes}
    bursts: dict = {b: [] for b in ("naive", "deque")}
    for _ in range(a.repeat):
        for md in modes:
            rtt = measure(md[0], md[1], a.n + warm)[warm:]
            q = statistics.quantiles(rtt, n=100)
            res[md].append((statistics.fmean(rtt) / 1e3, q[49] / 2e3, q[98] / 2e3))
        for b in bursts:
            per_msg = measure(b, True, (a.n + warm) * 2, burst=10)[warm // 5:]
            bursts[b].append(statistics.fmean(per_msg) / 1e3)
    print("bridge alone, in-process, a thread streaming 50000 samples into asyncio (best of 3):")
    for b in ("naive", "deque"):
        runs = [bridge_only(b, 50000) for _ in range(3)]
        print(f"  {b:<7} {min(r[0] for r in runs):6.2f} us/sample, cross-thread wake-ups: {min(r[1] for r in runs)}")
    print(f"{'bridge':<9} {'lowlat':<7} {'us/round trip':>14} {'hop p50 us':>11} {'hop p99 us':>11}   (all runs' means)")
    for md, runs in res.items():
        best = min(runs)
        allm = " ".join(f"{r[0]:.0f}" for r in runs)
        print(f"{md[0]:<9} {'on' if md[1] else 'off':<7} {best[0]:>14.1f} {best[1]:>11.1f} {best[2]:>11.1f}   ({allm})")
    print("hop = round trip / 2 (wall clock, perf_counter at the pinger); includes encode+decode on both sides.")
    print("bursts of 10 (10 puts, then 10 replies), lowlatency on, us per message (best; all runs):")
    for b, runs in bursts.items():
        print(f"  {b:<7} {min(runs):6.1f}   ({' '.join(f'{r:.0f}' for r in runs)})")


def in_process(n: int, repeat: int) -> None:
    """The round trip between two composed services: one session (local delivery) or a session each, against two
    processes (blocking reads, low latency), interleaved; medians of the runs' means."""
    warm = n // 10
    ways = {"one process, one session (composed)": one_session, "one process, two sessions": two_sessions,
            "two processes": lambda k: measure("blocking", True, k)}
    res: dict = {w: [] for w in ways}
    for _ in range(repeat):
        for w, fn in ways.items():
            res[w].append(statistics.fmean(fn(n + warm)[warm:]) / 1e3)
    print(f"ping-pong, Pose/Cmd JSON, {n} round trips after {warm} warm-up, median of {repeat} interleaved runs, "
          f"load avg {os.getloadavg()[0]:.1f}:")
    for w, runs in res.items():
        print(f"  {w:<38} {statistics.median(runs):7.1f} us/round trip   ({' '.join(f'{r:.0f}' for r in runs)})")


if __name__ == "__main__":
    main()
