"""The benchmark's outputs from its rows: results.parquet (one row per flown cell and tuning run) and
leaderboard.md (per scenario and delay, each method's rms (mean over seeds) and max (worst seed) per axis, the
best in bold, the ranks by the larger of x and y max, the tuned gains, and each row's command)."""
from __future__ import annotations

import math
import os

from services.benchmark import SCENARIO, VARIED, command, n_cells, run_seconds

METRICS = ("error_x_rms", "error_x_max", "error_y_rms", "error_y_max")  # cm
LAPS = ("lap_x_max", "lap_x_rms", "lap_y_max", "lap_y_rms")  # cm, a list per run
PARQUET, LEADERBOARD = "results.parquet", "leaderboard.md"


def frame(points: list, rows: dict):
    """A DataFrame of the points that have a row: their varied columns, seed, metrics, laps, command, status."""
    import pandas as pd

    out = []
    for p in points:
        r = rows.get(p.id)
        if r is None:
            continue
        out.append({"point": p.id, **{k: p.varied.get(k) for k in VARIED}, "seed": p.seed,
                    **{m: r.get(m, math.nan) for m in METRICS}, **{k: r.get(k) or [] for k in LAPS},
                    "wall_s": r.get("wall_s", math.nan), "status": r.get("status"), "error": r.get("error", ""),
                    "command": command(p.tree)})
    df = pd.DataFrame(out, columns=["point", *VARIED, "seed", *METRICS, *LAPS, "wall_s", "status", "error",
                                    "command"])
    df["gain"] = df["gain"].astype(float)
    return df


def write_parquet(df, out: str) -> str:
    path = os.path.join(out, PARQUET)
    df.to_parquet(path, index=False)
    return path


def summary(bench_df):
    """One row per (path, disturbance, link, delay, method) over its seeds: rms the mean, max the worst seed's,
    the worst seed and its command, the seeds flown."""
    rows = []
    ok = bench_df[bench_df.status == "ok"]
    for key, g in ok.groupby([*SCENARIO, "delay", "method"], sort=False):
        w = g[["error_x_max", "error_y_max"]].max(axis=1)
        at = g.loc[w.idxmax()]
        rows.append({**dict(zip([*SCENARIO, "delay", "method"], key)),
                     "gain_key": at.gain_key, "gain": at.gain, "x_rms": g.error_x_rms.mean(),
                     "x_max": g.error_x_max.max(), "y_rms": g.error_y_rms.mean(), "y_max": g.error_y_max.max(),
                     "worst": float(w.max()), "worst_seed": int(at.seed), "command": at.command, "seeds": len(g)})
    return rows


def leaderboard(bench, df, out: str, title: str, workers: int) -> str:
    """Write DIR/leaderboard.md; returns its path."""
    cells = df[df.phase == "bench"]
    rows = summary(cells)
    done = int((cells.status == "ok").sum())
    lines = [f"# {title}", "",
             f"{done} of {n_cells(bench)} cells flown ok ({len(cells) - done} failed), seeds "
             f"{', '.join(map(str, bench.seeds))}; tuning on {bench.tuning['path']} / {bench.tuning['disturbance']} / "
             f"{bench.tuning['link']}, seed {bench.tuning['seed']}. Errors in cm, desired minus true position per "
             "axis over the whole run: rms is the mean over seeds, max the worst seed's. Rank by the larger of x "
             "and y max (1 = best); the best of each column in bold.", ""]
    lines += [f"- {s}" for s in bench.skipped]
    if len(cells):
        wall = cells.wall_s.sum()
        lines += ["", f"Wall time of these cells: {_minutes(wall)} of one worker ({_minutes(wall / workers)} on "
                  f"{workers}); the whole matrix at the same cost per cell: "
                  f"{_minutes(estimate(bench, cells) / workers)} on {workers} workers."]
    tuned = df[(df.phase == "tune") & (df.status == "ok")]
    if len(tuned):
        lines += ["", "## Tuned gains", "", "| method | gain | " + " | ".join(f"{d:g} s" for d in bench.delays)
                  + " |", "|---|---|" + "---:|" * len(bench.delays)]
        chosen = {(r["method"], r["delay"]): r["gain"] for r in rows if r["gain_key"]}
        for m, g in tuned.groupby("method", sort=False):
            vals = [chosen.get((m, d)) for d in bench.delays]
            lines.append(f"| {m} | `{g.gain_key.iloc[0]}` | "
                         + " | ".join("" if v is None or math.isnan(v) else f"{v:g}" for v in vals) + " |")
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in SCENARIO), []).append(r)
    for where, rs in groups.items():
        lines += ["", f"## {title_of(where)}", "",
                  "| delay | method | gain | x rms | x max | y rms | y max | rank | seeds |",
                  "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        reproduce = []
        for delay in bench.delays:
            at = [r for r in rs if r["delay"] == delay]
            if not at:
                continue
            best = {c: min(r[c] for r in at) for c in ("x_rms", "x_max", "y_rms", "y_max")}
            order = sorted(at, key=lambda r: r["worst"])
            for r in at:
                vals = [_bold(f"{r[c]:.2f}", r[c] == best[c]) for c in ("x_rms", "x_max", "y_rms", "y_max")]
                gain = "" if not r["gain_key"] or math.isnan(r["gain"]) else f"{r['gain']:g}"
                lines.append(f"| {delay:g} s | {r['method']} | {gain} | {' | '.join(vals)} | "
                             f"{order.index(r) + 1} | {r['seeds']} |")
                reproduce.append(f"- {delay:g} s, {r['method']} (seed {r['worst_seed']}, the worst): "
                                 f"`{r['command']}`")
        lines += ["", "<details><summary>each row's worst seed, alone</summary>", "", *reproduce, "", "</details>"]
    lines += _laps(cells) + _worse_than_pd(cells)
    path = os.path.join(out, LEADERBOARD)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def estimate(bench, cells) -> float:
    """CPU-seconds of the whole matrix: each cell's simulated seconds at the wall time per simulated second of the
    flown cells of its method (of all flown cells for a method not flown yet)."""
    ok = cells[cells.status == "ok"]
    seconds = {path: run_seconds(bench, path) for path in bench.paths}
    flown = ok.assign(sim_s=ok.path.map(seconds))
    rate = (flown.groupby("method").wall_s.sum() / flown.groupby("method").sim_s.sum()).to_dict()
    every = flown.wall_s.sum() / flown.sim_s.sum() if len(flown) else 0.0
    per = len(bench.disturbances) * len(bench.links) * len(bench.sensors) * len(bench.delays) * len(bench.seeds)
    return sum(per * seconds[p] * rate.get(m, every) for m in bench.methods for p in bench.paths)


def title_of(where) -> str:
    """A scenario's heading: path / disturbance / link / sensors."""
    path, dist, link, sensing = where
    return f"{path} / {dist} / {link} link / {sensing} sensors"


def _minutes(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _bold(text: str, yes: bool) -> str:
    return f"**{text}**" if yes else text


def _laps(cells) -> list[str]:
    """The error per lap on the repeated paths: the larger of x and y max per lap, worst seed."""
    ok = cells[(cells.status == "ok") & (cells.lap_x_max.map(len) > 1)]
    lines = []
    for where, g in ok.groupby(list(SCENARIO), sort=False):
        n = max(g.lap_x_max.map(len))
        lines += ["", f"## Error per lap: {title_of(where)}", "",
                  "The larger of x and y max per lap (cm), worst seed.", "",
                  "| delay | method | " + " | ".join(f"lap {i + 1}" for i in range(n)) + " |",
                  "|---:|---|" + "---:|" * n]
        groups = g.groupby(["delay", "method"], sort=False)
        for (delay, method), h in sorted(groups, key=lambda kv: kv[0][0]):
            per = lap_worst(h)
            lines.append(f"| {delay:g} s | {method} | " + " | ".join(f"{v:.2f}" for v in per) + " |")
    return lines


def lap_worst(runs) -> list[float]:
    """Per lap, the larger of x and y max, the worst of the runs (their seeds)."""
    laps = [[max(a, b) for a, b in zip(x, y)] for x, y in zip(runs.lap_x_max, runs.lap_y_max)]
    n = min(map(len, laps))
    return [max(lap[i] for lap in laps) for i in range(n)]


def worse_than_pd(cells):
    """The cells (one seed each) where rct-da's max error on either axis is above PD's in the same cell."""
    ok = cells[cells.status == "ok"]
    key = [*SCENARIO, "delay", "seed"]
    both = ok[ok.method == "rct-da"].merge(ok[ok.method == "pd"], on=key, suffixes=("", "_pd"))
    return both[(both.error_x_max > both.error_x_max_pd) | (both.error_y_max > both.error_y_max_pd)]


def _worse_than_pd(cells) -> list[str]:
    bad = worse_than_pd(cells)
    if not ((cells.method == "pd").any() and (cells.method == "rct-da").any()):
        return []
    lines = ["", "## Where rct-da is worse than PD", "",
             f"Cells (one seed each) where rct-da's max error on x or y, over the whole run, is above PD's: "
             f"{len(bad)}.", ""]
    if len(bad):
        lines += ["| path | disturbance | link | sensors | delay | seed | rct-da x / y max | PD x / y max |",
                  "|---|---|---|---|---:|---:|---:|---:|"]
        for _, r in bad.iterrows():
            lines.append(f"| {r.path} | {r.disturbance} | {r.link} | {r.sensing} | {r.delay:g} s | {r.seed} | "
                         f"{r.error_x_max:.2f} / {r.error_y_max:.2f} | {r.error_x_max_pd:.2f} / "
                         f"{r.error_y_max_pd:.2f} |")
    return lines
