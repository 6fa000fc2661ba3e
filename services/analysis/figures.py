"""PNG figures of one run and of several runs side by side (matplotlib, Agg backend, no GUI)."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services.analysis.load import Run  # noqa: E402
from services.analysis.metrics import link_delays  # noqa: E402

DPI = 100
AXES = (("x", "north x"), ("y", "east y"))


def _layout(fig) -> None:
    # Fixed margins: tight_layout costs an extra full draw per figure (about a third of the report time).
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.09, top=0.9, hspace=0.3)


def _save(fig, out_dir: str, name: str) -> str:
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _title(run: Run) -> str:
    o = run.opts
    return f"{o.scenario} / {o.controller} / link delay {o.link.up.delay:g}/{o.link.down.delay:g} s (up/down)"


def position(run: Run, out_dir: str) -> str:
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, (ax, (_, name)) in enumerate(zip(axs, AXES)):
        ax.plot(run.t, run.xy_d[:, i], "k--", lw=1, label="desired")
        ax.plot(run.t, run.xy[:, i], lw=1, label="helicopter")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(f"Position response: {_title(run)}")
    _layout(fig)
    return _save(fig, out_dir, "position.png")


def error(run: Run, out_dir: str, err: dict) -> str:
    e = (run.xy_d - run.xy) * 100.0
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, (ax, (axis, name)) in enumerate(zip(axs, AXES)):
        ax.plot(run.t, e[:, i], lw=1)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{axis} error [cm]")
        ax.set_title(f"{name}: rms {err[axis]['rms']:.2f} cm, max {err[axis]['max']:.2f} cm", fontsize=9)
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(f"Tracking error (desired - actual): {_title(run)}")
    _layout(fig)
    return _save(fig, out_dir, "error.png")


def path(run: Run, out_dir: str) -> str:
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(run.xy_d[:, 1], run.xy_d[:, 0], "k--", lw=1, label="desired")
    ax.plot(run.xy[:, 1], run.xy[:, 0], lw=1, label="helicopter")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(f"Horizontal path (top view): {_title(run)}", fontsize=10)
    _layout(fig)
    fig.subplots_adjust(left=0.13)
    return _save(fig, out_dir, "path.png")


def link(run: Run, out_dir: str) -> str:
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, (direction, (sent, delivered)) in zip(axs, run.link.items()):
        d = link_delays(sent, delivered)
        ax.plot(d["t_sent"], d["delay"] * 1e3, ".", ms=2, label=f"delivered ({len(d['delay'])})")
        if len(d["t_lost"]):
            ax.plot(d["t_lost"], np.zeros(len(d["t_lost"])), "rx", ms=4, label=f"lost ({len(d['t_lost'])})")
        label = "up: air/gps -> ground/gps" if direction == "up" else "down: ground/ref -> air/ref"
        ax.set_title(f"{label}, {len(sent)} sent", fontsize=9)
        ax.set_ylabel("delay [ms]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("send time [s]")
    fig.suptitle("Link delay experienced per message (delivered minus sent log time)")
    _layout(fig)
    return _save(fig, out_dir, "link.png")


def report_figures(run: Run, out_dir: str, err: dict) -> list[str]:
    return [position(run, out_dir), error(run, out_dir, err), path(run, out_dir), link(run, out_dir)]


def compare_figures(runs: list[Run], labels: list[str], out_dir: str) -> list[str]:
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for run, label in zip(runs, labels):
        e = (run.xy_d - run.xy) * 100.0
        for i, ax in enumerate(axs):
            ax.plot(run.t, e[:, i], lw=1, label=label)
    for ax, (axis, _) in zip(axs, AXES):
        ax.set_ylabel(f"{axis} error [cm]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle("Tracking error (desired - actual), runs compared")
    _layout(fig)
    out = [_save(fig, out_dir, "compare_error.png")]
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(runs[0].xy_d[:, 1], runs[0].xy_d[:, 0], "k--", lw=1, label=f"desired ({runs[0].opts.scenario})")
    for run, label in zip(runs, labels):
        ax.plot(run.xy[:, 1], run.xy[:, 0], lw=1, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Horizontal paths (top view), runs compared")
    _layout(fig)
    fig.subplots_adjust(left=0.13)
    out.append(_save(fig, out_dir, "compare_path.png"))
    return out
