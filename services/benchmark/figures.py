"""The benchmark's figures: the error against the one-way delay per method and disturbance (one figure per
link and sensors, a panel per path and disturbance), and the error per lap on the repeated paths (a panel per delay)."""
from __future__ import annotations

import os

from services.benchmark import SCENARIO
from services.benchmark.tables import lap_worst, title_of


def draw(cells, out: str) -> list[str]:
    """Write the figures of the flown cells (a DataFrame, tables.frame) into out; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = cells[cells.status == "ok"].copy()
    if not len(ok):
        return []
    ok["worst"] = ok[["error_x_max", "error_y_max"]].max(axis=1)
    paths, dists = list(dict.fromkeys(ok.path)), list(dict.fromkeys(ok.disturbance))
    methods = list(dict.fromkeys(ok.method))
    # One colour per method in every panel (matplotlib's cycle restarts per axes, so a panel that lacks a
    # method would shift the colours of the others), and one legend for the figure.
    colour = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    files = []
    for (link, sensing), g in ok.groupby(["link", "sensing"], sort=False):
        fig, axes = plt.subplots(len(dists), len(paths), figsize=(3.2 * len(paths), 2.6 * len(dists)),
                                 squeeze=False, sharex=True)
        for (i, dist), (j, path) in ((a, b) for a in enumerate(dists) for b in enumerate(paths)):
            ax = axes[i][j]
            for m in methods:
                h = g[(g.disturbance == dist) & (g.path == path) & (g.method == m)]
                by = h.groupby("delay").worst
                if len(h):
                    ax.plot(by.median().index, by.median().values, "o-", ms=3, label=m, color=colour[m])
            ax.set_yscale("log")
            ax.set_title(f"{path} / {dist}", fontsize=9)
            ax.grid(alpha=0.3, which="both")
            if j == 0:
                ax.set_ylabel("max error, cm")
            if i == len(dists) - 1:
                ax.set_xlabel("one-way delay, s")
        _legend(fig, axes)
        fig.suptitle(f"larger of x and y max error, median over seeds ({link} link, {sensing} sensors)")
        files.append(_save(fig, out, f"error_vs_delay_{link}_{sensing}.png"))
    laps = ok[ok.lap_x_max.map(len) > 1]
    for where, g in laps.groupby(list(SCENARIO), sort=False):
        delays = sorted(set(g.delay))
        fig, axes = plt.subplots(1, len(delays), figsize=(3.2 * len(delays), 3.0), squeeze=False, sharey=True)
        for ax, d in zip(axes[0], delays):
            for m in methods:
                h = g[(g.delay == d) & (g.method == m)]
                if len(h):
                    per = lap_worst(h)
                    ax.plot(range(1, len(per) + 1), per, "o-", ms=3, label=m, color=colour[m])
            ax.set_yscale("log")
            ax.set_title(f"{d:g} s each way", fontsize=9)
            ax.set_xlabel("lap")
            ax.grid(alpha=0.3, which="both")
        axes[0][0].set_ylabel("max error per lap, cm")
        _legend(fig, axes)
        fig.suptitle(f"error per lap: {title_of(where)} (larger of x and y, worst seed)")
        files.append(_save(fig, out, "laps_" + "_".join(where).replace("+", "-") + ".png"))
    plt.close("all")
    return files


def _legend(fig, axes) -> None:
    """One legend under the panels, with every method drawn in any of them."""
    seen = {}
    for ax in axes.flat:
        for line in ax.get_lines():
            seen.setdefault(line.get_label(), line)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=min(len(seen), 8), fontsize=7)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))


def _save(fig, out: str, name: str) -> str:
    path = os.path.join(out, name)
    fig.savefig(path, dpi=110)
    return path
