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


def delay_estimate(run: Run, out_dir: str) -> str:
    """rct-da: the ground's Kalman estimate of the link against the configured values, with 1-sigma bands."""
    est = run.delay_estimates
    t = np.array([e["stamp_ns"] for e in est]) * 1e-9
    col = lambda name: np.array([e[name] for e in est])  # noqa: E731
    o = run.opts.link
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for direction, color in (("up", "C0"), ("down", "C1")):
        m, s, j = col(f"{direction}_delay_s"), col(f"{direction}_delay_std_s"), col(f"{direction}_jitter_s")
        axs[0].plot(t, m * 1e3, color=color, lw=1, label=f"{direction} delay estimate")
        axs[0].fill_between(t, (m - s) * 1e3, (m + s) * 1e3, color=color, alpha=0.2)
        axs[0].plot(t, j * 1e3, color=color, lw=1, ls=":", label=f"{direction} jitter estimate")
        axs[0].axhline(getattr(o, direction).delay * 1e3, color=color, ls="--", lw=0.8)
    axs[0].plot(t, col("playout_s") * 1e3, "k", lw=1, label="playout delay")
    axs[0].set_ylabel("[ms]")
    off, off_s = col("offset_s"), col("offset_std_s")
    axs[1].plot(t, off * 1e3, lw=1, label="clock offset estimate")
    axs[1].fill_between(t, (off - off_s) * 1e3, (off + off_s) * 1e3, alpha=0.2)
    axs[1].plot(t, (o.clock_offset + o.clock_drift_ppm * 1e-6 * t) * 1e3, "k--", lw=0.8,
                label=f"configured {o.clock_offset:g} s, {o.clock_drift_ppm:g} ppm")
    axs[1].set_ylabel("ground - helicopter [ms]")
    settled = t >= t[0] + 5.0  # the first seconds' wide priors would flatten the plot
    if settled.any():
        lo = min(0.0, *(col(f"{d}_delay_s")[settled].min() for d in ("up", "down")))
        hi = max(col("playout_s")[settled].max(), *(col(f"{d}_delay_s")[settled].max() for d in ("up", "down")))
        axs[0].set_ylim(lo * 1e3 - 50, hi * 1e3 * 1.2 + 50)
        band = max(5 * off_s[settled].max(), 0.005)
        axs[1].set_ylim((off[settled].min() - band) * 1e3, (off[settled].max() + band) * 1e3)
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("ground's clock [s]")
    fig.suptitle(f"Link estimate (Kalman, NTP-style; dashed: configured): {_title(run)}")
    _layout(fig)
    return _save(fig, out_dir, "delay_estimate.png")


def report_figures(run: Run, out_dir: str, err: dict) -> list[str]:
    out = [position(run, out_dir), error(run, out_dir, err), path(run, out_dir), link(run, out_dir)]
    if run.delay_estimates:
        out.append(delay_estimate(run, out_dir))
    return out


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
