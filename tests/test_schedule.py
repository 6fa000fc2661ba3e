"""One schedule, two executors: the in-process loop and the mesh executor step the same nodes in the order and on the
ports graph.SCHEDULE declares. The mesh executor runs here on in-memory shells (no zenoh): its very code, lockstep,
three services side by side in one event loop."""
import asyncio
from collections import defaultdict

import numpy as np
import pytest

from services import graph, messages, schedule
from services.clock import SimClock
from services.ground.core import make_ground
from services.inprocess import run
from services.mesh.executor import drive
from services.mesh.node import Received
from services.onboard.core import make_onboard
from services.options import build
from services.plant.core import ActuationDelay, make_plant
from services.rejects import Rejections

# kernels: the in-process run would compile RCT's step, the mesh's does not (services/jit.py): the same code here.
TREE = {"scenario": "step", "controller": "rct", "duration": 3.0, "actuation_delay": 1, "kernels": "python",
        "link": {"up": {"delay": 0.1, "loss": 20.0}, "down": {"delay": 0.06, "duplicate": 20.0}}}
NODES = {"plant": schedule.PlantNode, "onboard": schedule.OnboardNode, "ground": schedule.GroundNode}


class Sub:
    def __init__(self):
        self.q = asyncio.Queue()

    async def recv_timeout(self, timeout):
        return await asyncio.wait_for(self.q.get(), timeout)

    def drain(self):
        out = []
        while not self.q.empty():
            out.append(self.q.get_nowait())
        return out


class Pub:
    def __init__(self, subs, key):
        self.subs, self.key = subs, key

    def put(self, msg, t_ns):
        self.put_raw(messages.encode(msg), t_ns)

    def put_raw(self, raw, t_ns):
        msg = messages.decode(graph.kind_of(self.key), raw)
        for sub in self.subs[self.key]:
            sub.q.put_nowait(Received(self.key, msg, t_ns, raw))


class Shell:
    """What the mesh executor uses of services/mesh/shell.py's Shell, over an in-memory bus, in lockstep."""

    lockstep = True

    def __init__(self, name, opts, subs, barrier):
        self.name, self.opts, self._subs, self._barrier = name, opts, subs, barrier
        self.clock = SimClock()
        self.rejections = Rejections(name)
        self.deadline_misses = 0
        self.extra = None

    def key(self, suffix):
        return suffix

    def publisher(self, suffix, required=True, block=False):
        return Pub(self._subs, suffix)

    def subscribe(self, suffix):
        sub = Sub()
        self._subs[suffix].append(sub)
        return sub

    def track(self, suffix, counts):
        pass

    async def start(self):
        await self._barrier.wait()  # every service has subscribed

    def put_faults(self, pub, faults):
        for f in faults:
            pub.put(f, f.stamp_ns)

    async def report(self, suffix, columns, rows):
        pass

    def done(self, extra):
        self.extra = extra

    async def confirmed(self):
        return True


@pytest.fixture(scope="module")
def flights():
    """The same options through both executors, every node step recorded as (node, step, k, input keys, output
    keys); returns (in-process calls, series), (mesh calls by node, plant rows)."""
    calls = []
    patch = pytest.MonkeyPatch()
    for cls in NODES.values():
        for step in graph.steps_of(cls.name):
            def recorded(self, k, inputs, _run=getattr(cls, step.name), _step=step):
                out = _run(self, k, inputs)
                calls.append((_step.node, _step.name, k, tuple(inputs), tuple(key for key, _ in out)))
                return out
            patch.setattr(cls, step.name, recorded)
    try:
        _, series = run(build(TREE))
        inprocess, calls[:] = list(calls), []
        opts = build({**TREE, "mode": "mesh"})
        cores = {"plant": make_plant(opts), "onboard": make_onboard(opts), "ground": make_ground(opts)}
        nodes = {name: NODES[name](core, opts) for name, core in cores.items()}

        async def fly():
            subs, barrier = defaultdict(list), asyncio.Barrier(len(nodes))
            await asyncio.gather(*(drive(Shell(name, opts, subs, barrier), node) for name, node in nodes.items()))

        asyncio.run(fly())
    finally:
        patch.undo()
    mesh = defaultdict(list)
    for call in calls:
        mesh[call[0]].append(call)
    return (inprocess, series), (mesh, nodes["plant"].rows)


def _expected(opts):
    return [(s.node, s.name, k) for k in range(opts.n_ticks) for s in graph.SCHEDULE
            if not (s.sampled and k % opts.gps_every)]


def test_the_in_process_executor_steps_in_the_graphs_order_on_its_ports(flights):
    (calls, _), _ = flights
    assert [c[:3] for c in calls] == _expected(build(TREE))
    steps = {(s.node, s.name): s for s in graph.SCHEDULE}
    for node, name, _, inputs, outputs in calls:
        step = steps[node, name]
        assert inputs == tuple(p.key for p in step.inputs)
        assert set(outputs) <= set(step.outputs)
    assert any(graph.GPS_SENT in c[4] for c in calls) and any(graph.REF_SENT in c[4] for c in calls)


def test_the_mesh_executor_steps_each_node_in_the_same_order_and_flies_the_same(flights):
    (inprocess, series), (mesh, rows) = flights
    for node in NODES:
        assert mesh[node] == [c for c in inprocess if c[0] == node]
    assert rows[:, 0].size == series["t"].size
    np.testing.assert_array_equal(rows[:, 1:4], np.column_stack([series["x"], series["y"], series["z"]]))


def test_the_actuation_fifo_flies_the_newest_command_due_and_keeps_later_ones():
    cmd = lambda seq, lat=0.0: messages.Cmd(stamp_ns=0, seq=seq, lat=lat, lon=0.0, col=0.0, ped=0.0)  # noqa: E731
    trim = cmd(0, lat=0.5)
    fifo = ActuationDelay(2, trim)
    assert fifo.take(1) == (trim, True)  # trim before the first command takes effect
    for seq in (0, 1, 3):
        fifo.add(cmd(seq))
    assert fifo.take(2) == (cmd(0), True)
    assert fifo.take(4) == (cmd(1), False)  # tick 2's command never came: tick 1's is held over
    assert fifo.take(5) == (cmd(3), True)  # tick 3's waited for its turn
    fifo.add(cmd(2))  # too late: older than one already flown
    assert fifo.take(6) == (cmd(3), False)
