"""Test service for the mesh plumbing: a lockstep plant/onboard pair exchanging Pose/Cmd over the Node API.

plant:   publishes Pose seq 0..N-1 on heli/pose right after the barrier, waits for the Cmd with the same seq.
onboard: answers each Pose with a Cmd carrying the same seq and attachment time; the first Pose must be seq 0.
lonely:  opens a Node with a subscriber and exits (optionally by raising) to check there is no hang at exit.
"""
import argparse
import sys

from services import messages as m
from services.mesh import Node, add_zenoh_args, config_from_args, run_service


def pose(seq):
    return m.Pose(stamp_ns=seq * 20_000_000, seq=seq, x=float(seq), y=0.0, z=-1.0, u=0.0, v=0.0, w=0.0,
                  phi=0.0, theta=0.0, psi=0.0, p=0.0, q=0.0, r=0.0)


async def plant(node, a):
    pub = node.publisher(m.key(a.run, "heli/pose"))
    cmds = node.subscribe(m.key(a.run, "heli/cmd"))
    await node.barrier(a.run, "plant", ["plant", "onboard"], a.timeout, publishers=[pub])
    for seq in range(a.n):
        pub.put(pose(seq), seq * 1000)
        item = await cmds.recv_timeout(a.timeout)
        if item is None:
            sys.exit(f"plant: no cmd for pose {seq}")
        if item.msg.seq != seq or item.t_ns != seq * 1000:
            sys.exit(f"plant: expected cmd {seq}/{seq * 1000}, got {item.msg.seq}/{item.t_ns}")
    print(f"plant ok {a.n}", flush=True)


async def onboard(node, a):
    pub = node.publisher(m.key(a.run, "heli/cmd"))
    poses = node.subscribe(m.key(a.run, "heli/pose"))
    await node.barrier(a.run, "onboard", ["plant", "onboard"], a.timeout, publishers=[pub])
    for i in range(a.n):
        item = await poses.recv_timeout(a.timeout)
        if item is None:
            sys.exit(f"onboard: pose {i} never came")
        if item.msg.seq != i:
            sys.exit(f"onboard: expected pose seq {i}, got {item.msg.seq} (first message lost?)")
        pub.put(m.Cmd(stamp_ns=item.msg.stamp_ns, seq=item.msg.seq, lat=0.0, lon=0.0, col=0.1, ped=0.0), item.t_ns)
    print(f"onboard ok {a.n}", flush=True)


async def lonely(node, a):
    node.subscribe(m.key(a.run, "**"))
    node.publisher(m.key(a.run, "heli/pose")).put(pose(0), 0)
    if a.raise_:
        raise RuntimeError("lonely: deliberate failure")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["plant", "onboard", "lonely"])
    p.add_argument("--run", default="t")
    p.add_argument("-n", type=int, default=50)
    p.add_argument("--timeout", type=float, default=10.0)
    p.add_argument("--raise", dest="raise_", action="store_true")
    add_zenoh_args(p)
    a = p.parse_args()
    role = globals()[a.role]

    async def go():
        async with Node(config_from_args(a), name=a.role) as node:
            await role(node, a)

    run_service(go)


if __name__ == "__main__":
    main()
