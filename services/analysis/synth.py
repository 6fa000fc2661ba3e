"""Realistic run logs without the mesh: the in-process loop, recording every message as the mesh logger would.

Same tick order as services.inprocess.run (so the summary is identical); keys and times as on the mesh:
sent messages get log_time = t_k, delivered copies (ground/gps, air/ref) their delivery time, publish_time =
stamp_ns, sequence = seq; like the lockstep link service, every copy is recorded (also those due after the last
tick), lost messages as Lost on <delivered key>/lost, LinkStats every 250 sent and at the end. Ends with a 'done'
Status per service.
"""
from __future__ import annotations

import json

import numpy as np

from services import messages
from services.clock import to_ns, wall_seconds
from services.inprocess import SERIES, make_cores, make_links, make_summary
from services.link.delivery import LinkReceiver
from services.logger.recorder import Recorder
from services.logger.service import run_record
from services.options import RunOptions
from services.plant.model import world_velocity

STATS_EVERY = 250  # as the link service: a LinkStats every this many sent messages


class RecordingPath:
    """One link direction (the in-process LinkReceiver) that also records what the link service publishes."""

    def __init__(self, link, dt, rec: Recorder, run: str, direction: str, sent: str, delivered: str):
        self.link, self.receiver = link, LinkReceiver(link, dt)
        self.rec, self.direction = rec, direction
        self.sent_key, self.delivered_key = messages.key(run, sent), messages.key(run, delivered)
        self.lost_key, self.stats_key = self.delivered_key + "/lost", messages.key(run, f"link/{direction}/stats")
        self.n_sent = self.n_lost = self.n_stats = 0

    def due(self, k: int):
        return self.receiver.due(k)

    def send(self, msg) -> None:
        data = messages.encode(msg)
        rec, t_ns = self.rec, msg.stamp_ns
        rec.record(self.sent_key, data, t_ns, t_ns, msg.seq)
        copies = self.receiver.arrive(msg, len(data))
        if not copies:
            lost = messages.Lost(stamp_ns=t_ns, seq=self.n_lost, lost_seq=msg.seq)
            rec.record(self.lost_key, messages.encode(lost), t_ns, t_ns, lost.seq)
            self.n_lost += 1
        for t_d_ns in copies:  # lockstep link: every copy goes out at once, stamped with its delivery time
            rec.record(self.delivered_key, data, t_d_ns, t_ns, msg.seq)
        self.n_sent += 1
        if self.n_sent % STATS_EVERY == 0:
            self.stats(t_ns)

    def stats(self, t_ns: int) -> None:
        st = messages.LinkStats(stamp_ns=t_ns, seq=self.n_stats, direction=self.direction, **self.link.stats_dict())
        self.rec.record(self.stats_key, messages.encode(st), t_ns, t_ns, st.seq)
        self.n_stats += 1


def record_run(opts: RunOptions, path: str, run: str = "synth") -> tuple[dict, dict]:
    """Fly `opts` in process, write the MCAP log to `path`; returns (summary, series) like inprocess.run."""
    tree = opts.to_tree()
    rec = Recorder(path, metadata={"run": run_record(tree, run)})
    key = lambda suffix: messages.key(run, suffix)  # noqa: E731
    try:
        plant, onboard, ground = make_cores(opts)
        link_up, link_down = make_links(opts)
        n, dt = opts.n_ticks, opts.dt
        up = RecordingPath(link_up, dt, rec, run, "up", "air/gps", "ground/gps")
        down = RecordingPath(link_down, dt, rec, run, "down", "ground/ref", "air/ref")
        k_pose, k_cmd = key("heli/pose"), key("heli/cmd")
        path = opts.path
        data = np.empty((n, len(SERIES)))
        t0 = wall_seconds()
        for k in range(n):
            t = k * dt
            t_ns = to_ns(t)
            pose = plant.pose()
            rec.record(k_pose, messages.encode(pose), t_ns, pose.stamp_ns, pose.seq)
            for msg in up.due(k):
                ground.on_gps(msg)
            for msg in down.due(k):
                onboard.on_ref(msg)
            down.send(ground.tick(k))
            cmd, gps = onboard.tick(k, pose)
            rec.record(k_cmd, messages.encode(cmd), t_ns, cmd.stamp_ns, cmd.seq)
            if gps is not None:
                up.send(gps)
            s = plant.state
            (xd, yd, zd), _, _ = path.sample(t)
            applied = onboard.ref
            data[k] = (t, xd, yd, zd, s[0], s[1], s[2], *world_velocity(s), s[6], s[7], s[8], s[9], s[10], s[11],
                       cmd.lat, cmd.lon, cmd.col, cmd.ped, applied.cn_x, applied.cn_y)
            plant.advance(cmd)
        wall = wall_seconds() - t0
        t_end = to_ns((n - 1) * dt) if n else 0
        up.stats(t_end)
        down.stats(t_end)
        published = dict(rec.counts)
        for seq_service in ("plant", "onboard", "ground", "link"):
            st = messages.Status(stamp_ns=t_end, seq=0, service=seq_service, state="done",
                                 message=json.dumps({"published": {}}))
            rec.record(key(f"ctl/{seq_service}"), messages.encode(st), t_end, t_end, 0)
    finally:
        rec.close()
    series = {name: data[:, i].copy() for i, name in enumerate(SERIES)}
    summary = make_summary(opts, series, wall, "in-process")
    summary["link"] = {"up": link_up.stats_dict(), "down": link_down.stats_dict()}
    if ground.rct is not None:
        summary["rct"] = {"fixes_used": ground.fixes_used, "diverged": bool(ground.rct.diverged)}
    summary["recorded"] = published
    return summary, series
