"""metrics.json of a recorded run: the launcher's summary.json definitions, plus the link timing as measured."""
from __future__ import annotations

import numpy as np

from services.analysis.load import Run
from services.inprocess import delay_s
from services.metrics import tracking_error


def link_delays(sent, delivered) -> dict:
    """Per delivered copy: send time (s) and delay (s), matched by seq; and the send times of lost messages."""
    if not len(sent):
        z = np.zeros(0)
        return {"t_sent": z, "delay": z, "t_lost": z}
    size = int(max(sent.seq.max(), delivered.seq.max() if len(delivered) else 0)) + 1
    sent_at = np.full(size, -1, dtype=np.int64)
    sent_at[sent.seq] = sent.log_ns
    ok = sent_at[delivered.seq] >= 0 if len(delivered) else np.zeros(0, bool)
    t_s = sent_at[delivered.seq[ok]]
    got = np.zeros(size, bool)
    got[delivered.seq] = True
    lost = sent.log_ns[~got[sent.seq]]
    return {"t_sent": t_s * 1e-9, "delay": (delivered.log_ns[ok] - t_s) * 1e-9, "t_lost": lost * 1e-9}


def link_summary(sent, delivered) -> dict:
    d = link_delays(sent, delivered)
    delay = d["delay"]
    out = {"sent": len(sent), "delivered": len(delivered), "lost": len(d["t_lost"]),
           "duplicated": int(len(delivered) - len(np.unique(delivered.seq)))}
    if len(delay):
        out["delay_s"] = {"mean": float(delay.mean()), "median": float(np.median(delay)),
                          "p95": float(np.percentile(delay, 95)), "min": float(delay.min()),
                          "max": float(delay.max())}
    return out


def metrics(run: Run) -> dict:
    opts = run.opts
    out = {
        "scenario": opts.scenario,
        "controller": opts.controller,
        "delay_s": delay_s(opts),
        "seed": opts.seed,
        "mode": opts.mode,
        "clock": opts.clock,
        "sim_s": len(run.t) * opts.dt,
        "error_cm": tracking_error(run.xy_d, run.xy),
        "run": run.run_id,
        "file": run.path,
        "link_measured": {d: link_summary(*cols) for d, cols in run.link.items()},
    }
    if run.link_stats:
        out["link"] = run.link_stats
    return out
