"""`python -m services.analysis faults RUN -o DIR`: the fault run's figure from its MCAP log alone.

Tracking error and the compensation C_N applied onboard against time, the link's outage windows (from the run's
options in the log's metadata) shaded, and every fault event (air/fault, ground/fault, launcher/fault) marked.
The per-tick values are the Series reports the plant and the onboard put on the mesh at the end of the run.
"""
from __future__ import annotations

import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from services import graph, messages  # noqa: E402
from services.analysis.load import resolve  # noqa: E402
from services.logger.reader import LogFileError, iter_records, read_metadata  # noqa: E402
from services.options import build  # noqa: E402

FAULT_KEYS = graph.FAULTS
COLOURS = {"down": "tab:red", "up": "tab:blue"}


def fault_events(path: str) -> list[dict]:
    out = []
    for topic, _, _, _, data in iter_records(path):
        if topic.split("/", 2)[-1] in FAULT_KEYS:
            f = messages.decode("fault", data)
            out.append({"t": f.stamp_ns * 1e-9, "source": f.source, "what": f.what})
    return sorted(out, key=lambda f: f["t"])


def faults_figure(path: str, out_dir: str) -> str:
    from services.mesh_run import series_from_log

    path = resolve(path)
    meta = read_metadata(path).get("run") or {}
    if "options_json" not in meta:
        raise LogFileError(f"{path}: no run metadata (not a rotorlink run log?)")
    opts = build(json.loads(meta["options_json"]))
    s = series_from_log(opts, path)
    events = fault_events(path)
    fig, axs = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for ax in axs:
        for d in ("down", "up"):
            for i, (t1, t2) in enumerate(getattr(opts.link, d).outages):
                ax.axvspan(t1, t2, color=COLOURS[d], alpha=0.12, label=f"{d}-link outage" if i == 0 else None)
        for ev in events:
            ax.axvline(ev["t"], color="0.6", lw=0.6, ls=":")
    for axis, name in (("x", "north"), ("y", "east")):
        axs[0].plot(s["t"], 100 * (s[f"{axis}_d"] - s[axis]), lw=1, label=f"error {axis} ({name})")
        axs[1].plot(s["t"], 100 * s[f"cn_{axis}"], lw=1, label=f"C_N {axis}")
    axs[0].set_ylabel("tracking error [cm]")
    axs[1].set_ylabel("C_N applied onboard [cm]")
    axs[1].set_xlabel("t [s]   (dotted: fault events)")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2)
    axs[0].set_title(f"{opts.scenario} / {opts.controller}: faults and failsafes ({len(events)} events)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=0.93, hspace=0.15)
    os.makedirs(out_dir, exist_ok=True)
    out = os.path.join(out_dir, "faults.png")
    fig.savefig(out, dpi=100)
    plt.close(fig)
    with open(os.path.join(out_dir, "faults.json"), "w") as f:
        json.dump(events, f, indent=1)
    return out
