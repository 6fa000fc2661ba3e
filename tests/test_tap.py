"""The logger's copy of the data keys in sim clock (graph.TAPPED): batched by their owners in put order, unpacked
and checked by the logger, recorded as if received on the key itself."""
import os

import pytest

from services import graph, messages as m
from services.logger.reader import iter_records
from services.mesh import tap as taps
from services.mesh.tap import untap
from services.mesh.node import Received
from services.mesh_run import run_mesh
from services.options import build
from services.rejects import Rejections

PREFIX = m.key("r", "")


def pose(k: int) -> m.Pose:
    return m.Pose(stamp_ns=k * 20_000_000, seq=k, x=0.1 * k, y=0.0, z=-1.0, u=0.0, v=0.0, w=0.0, phi=0.0,
                  theta=0.0, psi=0.0, p=0.0, q=0.0, r=0.0)


class Recorded:
    def __init__(self):
        self.msgs = []

    def put(self, msg, t_ns):
        self.msgs.append((msg, t_ns))


TAP_PLANT = graph.tap("plant")


def tap_item(tap: m.Tap, key: str = TAP_PLANT) -> Received:
    raw = m.encode(tap)
    return Received(PREFIX + key, m.decode("tap", raw), tap.stamp_ns, raw)


def test_a_tap_batches_in_order_and_flushes_what_is_left():
    pub = Recorded()
    tap = taps.TapSender(pub, "plant")
    n = taps.TAP_EVERY + 7
    for k in range(n):
        tap.add(graph.POSE, 1000 + k, m.encode(pose(k)))
    assert len(pub.msgs) == 1 and len(pub.msgs[0][0].t_ns) == taps.TAP_EVERY
    tap.flush()
    tap.flush()  # nothing left: no empty batch
    batches = [msg for msg, _ in pub.msgs]
    assert [b.seq for b in batches] == [0, 1]
    assert [t for b in batches for t in b.t_ns] == [1000 + k for k in range(n)]
    assert {k for b in batches for k in b.keys} == {graph.POSE}
    assert all(len(m.encode(b)) < 64_000 for b in batches)  # one zenoh batch each (never fragmented)


def test_untap_gives_the_messages_as_received_on_their_key():
    payloads = [m.encode(pose(k)) for k in range(3)]
    tap = m.Tap(stamp_ns=40_000_000, seq=0, service="plant", keys=[graph.POSE] * 3, t_ns=[5, 6, 7],
                data=payloads)
    rejected = Rejections("logger")
    items = untap(tap_item(tap), PREFIX, rejected)
    assert [(i.key, i.t_ns, i.raw, i.msg.seq) for i in items] == \
        [(PREFIX + graph.POSE, t, p, k) for k, (t, p) in enumerate(zip([5, 6, 7], payloads))]
    assert not rejected.as_dict()


def test_keys_its_sender_does_not_own_are_refused_the_rest_kept():
    cmd = m.encode(m.Cmd(stamp_ns=0, seq=0, lat=0.0, lon=0.0, col=0.0, ped=0.0))
    tap = m.Tap(stamp_ns=1, seq=0, service="plant", keys=[graph.CMD, graph.POSE, "ctl/plant"], t_ns=[1, 1, 1],
                data=[cmd, m.encode(pose(0)), b"{}"])
    rejected = Rejections("logger")
    assert [i.key for i in untap(tap_item(tap), PREFIX, rejected)] == [PREFIX + graph.POSE]
    assert rejected.as_dict() == {PREFIX + TAP_PLANT: {"bad tap": 2}}


@pytest.mark.parametrize("service", ["onboard", "evil"])
def test_a_tap_on_another_services_key_is_refused(service):
    tap = m.Tap(stamp_ns=1, seq=0, service=service, keys=[graph.POSE], t_ns=[1], data=[m.encode(pose(0))])
    rejected = Rejections("logger")
    assert untap(tap_item(tap), PREFIX, rejected) == []
    assert rejected.as_dict() == {PREFIX + TAP_PLANT: {"bad tap": 1}}


def test_a_bad_payload_inside_a_tap_is_dropped_and_counted_the_rest_kept():
    tap = m.Tap(stamp_ns=1, seq=0, service="plant", keys=[graph.POSE] * 3, t_ns=[1, 2, 3],
                data=[m.encode(pose(0)), b'{"type":"pose","x":"left"}', m.encode(pose(2))])
    rejected = Rejections("logger")
    items = untap(tap_item(tap), PREFIX, rejected)
    assert [i.msg.seq for i in items] == [0, 2]
    assert rejected.as_dict() == {PREFIX + TAP_PLANT: {"undecodable": 1}}


def test_a_tap_with_more_times_than_payloads_does_not_decode():
    with pytest.raises(ValueError, match="times"):  # not even built
        m.Tap(stamp_ns=1, seq=0, service="plant", keys=[graph.POSE], t_ns=[1], data=[])
    raw = b'{"type":"tap","stamp_ns":1,"seq":0,"service":"plant","keys":["heli/pose"],"t_ns":[1],"data":[]}'
    with pytest.raises(m.MessageError, match="times"):
        m.decode("tap", raw)


def test_the_sim_log_holds_every_lockstep_message_with_its_put_time(tmp_path):
    out = str(tmp_path)
    opts = build({"scenario": "circle", "duration": 4.0, "mode": "mesh", "out": out})
    summary, _ = run_mesh(opts, out, quiet=True)
    log = os.path.join(out, "run.mcap")
    for suffix in (graph.POSE, graph.CMD):
        records = list(iter_records(log, topics=[m.key(summary["run_id"], suffix)]))
        assert [seq for _, _, _, seq, _ in records] == list(range(opts.n_ticks))  # every tick, once, in order
        # lockstep puts are stamped with their tick's time (the attachment, MCAP log_time)
        assert [lt for _, lt, _, _, _ in records] == [k * 20_000_000 for k in range(opts.n_ticks)]
    for suffix in (graph.GPS_SENT, graph.GPS, graph.REF_SENT, graph.REF):  # one per ground sample
        records = list(iter_records(log, topics=[m.key(summary["run_id"], suffix)]))
        assert [seq for _, _, _, seq, _ in records] == list(range(opts.n_samples)), suffix
    topics = {t for t, *_ in iter_records(log)}
    assert not any("/tap/" in t for t in topics)  # the batches themselves are transport, not recorded
