"""Property-based: arbitrary and adversarial messages into every decoder and every core's input: zero crashes, and
each refusal counted (services/rejects.py)."""
import json

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services import compose, graph
from services import messages as m
from services.link.delivery import LinkReceiver
from services.logger.service import Drain
from services.mesh.statuses import StatusReader
from services.options import build
from services.rejects import Rejected

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
OPTS = build({"scenario": "circle", "controller": "rct", "duration": 4.0})

ints = st.one_of(st.integers(-2**70, 2**70), st.sampled_from([0, -1, 2**63 - 1, 2**63, 10**9, 10**12 * 1000]))
floats = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from([0.0, 1e300, -1e300, 1e5]))
seqs = st.one_of(st.integers(0, 50), ints)


def _struct(cls):
    """Valid-typed instances of `cls` with arbitrary numbers (a negative seq the type itself refuses)."""
    fields = {}
    for f in msgspec.structs.fields(cls):
        if f.type is float:
            fields[f.name] = floats
        elif f.type is int:
            fields[f.name] = seqs if f.name == "seq" else ints
        elif f.type is str:
            fields[f.name] = st.text(max_size=30)
    return st.builds(lambda **kw: _make(cls, kw), **fields).filter(lambda x: x is not None)


def _make(cls, kw):
    try:
        return cls(**kw)
    except (ValueError, TypeError):
        return None


anything = st.one_of(st.none(), st.integers(), st.text(max_size=10), st.binary(max_size=10),
                     st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))


def messages_of(cls):
    others = [_struct(c) for c in (m.Gps, m.Ref, m.Pose, m.Status) if c is not cls]
    return st.one_of(_struct(cls), _struct(cls), *others, anything)


# --- decoders ---------------------------------------------------------------------------------------------------

json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(), st.text()),
                           lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(), c, max_size=4)),
                           max_leaves=12)


@FAST
@given(kind=st.sampled_from(sorted(m.KINDS)), data=st.one_of(st.binary(max_size=200), json_values.map(
    lambda v: json.dumps(v).encode())))
def test_every_decoder_raises_only_message_error(kind, data):
    try:
        msg = m.decode(kind, data)
    except m.MessageError:
        return
    assert isinstance(msg, m.KINDS[kind])


@FAST
@given(kind=st.sampled_from(sorted(m.KINDS)), fields=st.dictionaries(
    st.sampled_from(["stamp_ns", "seq", "x", "y", "lat", "service", "state", "message", "x_d", "sent", "extra"]),
    json_values, max_size=8))
def test_decoders_on_near_miss_objects(kind, fields):
    try:
        m.decode(kind, json.dumps({"type": kind, **fields}).encode())
    except m.MessageError:
        pass


# --- cores ------------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ground():
    return compose.make_ground(OPTS)


@FAST
@given(batch=st.lists(messages_of(m.Gps), min_size=1, max_size=8))
def test_ground_core_on_gps(ground, batch):
    for msg in batch:
        before = sum(ground.rejected.values())
        ground.on_gps(msg)
        if not isinstance(msg, m.Gps):
            assert sum(ground.rejected.values()) == before + 1
    ref = ground.tick(ground._seq)  # what it sends next is still a valid path message
    assert isinstance(ref, m.Ref)


@pytest.fixture(scope="module")
def onboard():
    return compose.make_onboard(OPTS)


@FAST
@given(batch=st.lists(messages_of(m.Ref), min_size=1, max_size=8))
def test_onboard_core_on_ref(onboard, batch):
    plant = compose.make_plant(OPTS)
    k = onboard._cmd_seq
    for msg in batch:
        before = sum(onboard.rejected.values())
        onboard.on_ref(msg, k)
        if not isinstance(msg, m.Ref) or abs(getattr(msg, "x_d", 0.0)) > 1e5:
            assert sum(onboard.rejected.values()) == before + 1
    cmd, _ = onboard.tick(k, plant.pose())  # the command flown is still a valid one
    assert isinstance(cmd, m.Cmd)


@FAST
@given(batch=st.lists(st.one_of(messages_of(m.Gps), st.tuples(st.integers(0, 40), st.integers(0, 3))),
                      min_size=1, max_size=30), strict=st.booleans())
def test_link_receiver_arrive(batch, strict):
    rx = LinkReceiver(compose.make_link(OPTS, "up"), OPTS.dt, "up", strict_seq=strict, max_lead_ns=10**9)
    refused = 0
    for item in batch:
        if isinstance(item, tuple):  # a legitimate-looking fix: consecutive seq, stamps on the tick grid
            seq, dk = item
            item = m.Gps(stamp_ns=(rx.arrived_through + 1 + dk) * 20_000_000, seq=rx.arrived_through + 1 + dk // 3,
                         x=0.0, y=0.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0)
        try:
            copies = rx.arrive(item, 120, now_ns=10**9)
        except Rejected:
            refused += 1
            continue
        assert all(isinstance(t, int) for t in copies)
    assert sum(rx.rejected.values()) == refused
    rx.due(10**6)


statuses = st.builds(
    lambda svc, state, msg, seq: m.Status(stamp_ns=0, seq=seq, service=svc, state=state, message=msg),
    st.sampled_from(["plant", "ground", "onboard", "logger", "launcher", "viewer", "evil", ""]),
    st.sampled_from(["done", "error", "running", "ready", "stop", "start", "x"]),
    st.one_of(st.text(max_size=40), json_values.map(json.dumps),
              st.dictionaries(st.sampled_from(["published", "x", "y"]), st.one_of(
                  json_values, st.dictionaries(st.sampled_from(
                      [m.key("r", s) for s in graph.TOPICS] + ["rotorlink/r/evil", "x"]), json_values)),
                  max_size=3).map(json.dumps)),
    st.integers(0, 5))
keys = st.one_of(st.none(), st.sampled_from([m.key("r", graph.ctl(s)) for s in ("plant", "ground", "evil")]))


@FAST
@given(batch=st.lists(st.tuples(st.one_of(statuses, anything), keys), min_size=1, max_size=10))
def test_logger_drain_on_status(batch):
    drain = Drain(["plant", "ground", "onboard", "logger"], "r", max_count=1000)
    for st_, key in batch:
        drain.on_status(st_, key)
    assert all(type(n) is int and 0 <= n <= 3 * 1000 for n in drain.announced.values())
    owned = {m.key("r", s) for svc in ("plant", "ground", "onboard") for s in graph.published_by(svc)}
    assert set(drain.announced) <= owned
    drain.short({})


class _Progress:
    def __init__(self):
        self.calls = []

    def update(self, t, pos):
        assert isinstance(pos["x"], float) and isinstance(pos["y"], float)
        self.calls.append(t)


@FAST
@given(batch=st.lists(st.tuples(st.one_of(statuses, anything), keys), min_size=1, max_size=10))
def test_launcher_status_handler(batch):
    reader = StatusReader("r", ["plant", "ground", "onboard", "logger"])
    reports, progress = {}, _Progress()
    for st_, key in batch:
        reader.handle(st_, key, reports, progress)
    assert all(isinstance(v, dict) for v in reports.values())
    assert set(reports) <= {"plant", "ground", "onboard", "logger"}


def test_forged_stale_ref_and_far_future_gps_are_refused_not_raised():
    """The issue's two crashes: a Ref stamped older than the last (even 0) and a Gps 1000 s ahead."""
    rx = LinkReceiver(compose.make_link(OPTS, "down"), OPTS.dt, "down", max_lead_ns=2 * 10**9)
    ref = m.Ref(stamp_ns=40_000_000, seq=0, x_d=0.0, y_d=0.0, z_d=0.0, vx_d=0.0, vy_d=0.0)
    rx.arrive(ref, 100, now_ns=40_000_000)
    with pytest.raises(Rejected):
        rx.arrive(m.Ref(stamp_ns=0, seq=1, x_d=0.0, y_d=0.0, z_d=0.0, vx_d=0.0, vy_d=0.0), 100, now_ns=60_000_000)
    up = LinkReceiver(compose.make_link(OPTS, "up"), OPTS.dt, "up", max_lead_ns=2 * 10**9)
    with pytest.raises(Rejected):
        up.arrive(m.Gps(stamp_ns=1000 * 10**9, seq=0, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0), 100, now_ns=0)
    assert rx.rejected == {"stale stamp": 1} and up.rejected == {"future stamp": 1}
    assert up.arrived_through == -1  # the refused message moved nothing


def test_drain_ignores_absurd_and_unowned_counts():
    drain = Drain(["plant", "ground"], "r", max_count=100)
    forged = m.Status(stamp_ns=0, seq=0, service="ground", state="done",
                      message=json.dumps({"published": {m.key("r", graph.REF_SENT): 10**9}}))
    drain.on_status(forged, m.key("r", graph.ctl("ground")))
    assert drain.announced == {} and "ground" not in drain.done
    wrong = m.Status(stamp_ns=0, seq=0, service="ground", state="done",
                     message=json.dumps({"published": {m.key("r", graph.CMD): 5}}))
    drain.on_status(wrong, m.key("r", graph.ctl("ground")))
    drain.on_status(m.Status(stamp_ns=0, seq=0, service="plant", state="done", message="{}"),
                    m.key("r", graph.ctl("ground")))  # the plant's done on the ground's key
    assert drain.done == set()
    assert drain.rejected.as_dict() == {m.key("r", graph.ctl("ground")): {
        "absurd count": 1, "not owner": 1, "service mismatch": 1}}


class _Node:
    def __init__(self):
        self.said = []

    def status(self, run, me, state, message=""):
        self.said.append((me, state, message))


def test_the_launcher_answers_only_the_done_reports_it_takes():
    """A forged done is refused and not answered (it was: an open mesh's flood of them came back as a flood of
    acks); a flood of well-formed ones is answered at most once per ACK_INTERVAL_S."""
    from services.mesh.statuses import max_announced
    from services.mesh_run import Run

    run = Run(OPTS, "/nonexistent", "r", quiet=True)
    run.statuses, run._node = StatusReader("r", run.names, max_count=max_announced(OPTS)), _Node()
    key = m.key("r", graph.ctl("ground"))
    forged = m.Status(stamp_ns=0, seq=0, service="ground", state="done",
                      message=json.dumps({"published": {m.key("r", graph.REF_SENT): 10**9}}))
    for _ in range(100):
        run._on_status(forged, _Progress(), key)
    assert run._node.said == [] and "ground" not in run.reports
    real = m.Status(stamp_ns=0, seq=1, service="ground", state="done",
                    message=json.dumps({"published": {m.key("r", graph.REF_SENT): 10}}))
    for _ in range(100):
        run._on_status(real, _Progress(), key)
    assert run._node.said == [("launcher", "received", "ground")]
