"""Realistic run logs without the mesh: the in-process loop with an Observer that records every message as the mesh's
logger would (keys, log_time = the time it appears on the mesh, publish_time = stamp_ns, sequence = seq), then a
'done' Status per service. Used by the analysis tests and benchmarks."""
from __future__ import annotations

import json

from services import graph
from services import messages
from services.inprocess import Observer
from services.inprocess import run as run_inprocess
from services.logger.recorder import Recorder
from services.logger.service import run_record
from services.options import RunOptions


class Recording(Observer):
    def __init__(self, rec: Recorder, run_id: str):
        self.rec, self.run_id = rec, run_id

    def on(self, suffix: str, msg, t_ns: int) -> None:
        self.rec.record(messages.key(self.run_id, suffix), messages.encode(msg), t_ns, msg.stamp_ns, msg.seq)


def record_run(opts: RunOptions, path: str, run: str = "synth") -> tuple[dict, dict]:
    """Fly `opts` in process, write the MCAP log to `path`; returns (summary, series) like inprocess.run."""
    rec = Recorder(path, metadata={"run": run_record(opts.to_tree(), run)})
    try:
        summary, series = run_inprocess(opts, Recording(rec, run))
        t_end = int(round((opts.n_ticks - 1) * opts.dt * 1e9))
        for service in ("plant", "onboard", "ground"):
            st = messages.Status(stamp_ns=t_end, seq=0, service=service, state="done",
                                 message=json.dumps({"published": {}}))
            rec.record(messages.key(run, graph.ctl(service)), messages.encode(st), t_end, t_end, 0)
        summary["recorded"] = dict(rec.counts)
    finally:
        rec.close()
    return summary, series
