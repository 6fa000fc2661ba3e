"""`python -m services.analysis sweep DIR`: the figures of a sweep (services/sweep), as PNGs in DIR.

- `sweep_<option>.png` per varied option: error (cm; x and y, rms and max) against the option, one line per
  combination of the other grid options: the median over seeds, and a band from the smallest to the largest
  seed. Options of [random] are drawn as one dot per run.
- `heatmap_<a>_<b>.png` for the first two grid options with several values: median max error over seeds.
- `stability.png`, `stability.md`, `stability.json` when a delay and `controller` (with `pd`) are varied: the
  stability boundary, the smallest delay at which a compensator no longer beats PD, i.e. its median over seeds of
  the max error (the larger of x and y) is no smaller than PD's at the same delay and other options.
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import os

import numpy as np

METRICS = (("error_x_rms", "x rms"), ("error_x_max", "x max"), ("error_y_rms", "y rms"), ("error_y_max", "y max"))
DELAYS = ("link.delay", "link.up.delay", "link.down.delay")


def load_rows(out: str) -> tuple[list[dict], list[str], list[str]]:
    """(rows with status ok, varied options, those from [grid]) of a sweep directory."""
    meta = {}
    if os.path.exists(os.path.join(out, "spec.json")):
        with open(os.path.join(out, "spec.json")) as f:
            meta = json.load(f)
    path = os.path.join(out, "results.jsonl")
    if os.path.exists(path):
        with open(path) as f:
            rows = list({r["point"]: r for r in (json.loads(line) for line in f if line.strip())}.values())
    else:
        with open(os.path.join(out, "results.csv"), newline="") as f:
            rows = [{k: _number(v) for k, v in r.items()} for r in csv.DictReader(f)]
    varied = meta.get("varied") or [k for k in (rows[0] if rows else {}) if k not in _FIXED]
    grid = meta.get("grid") or varied
    return [r for r in rows if r.get("status") == "ok"], varied, grid


_FIXED = {"point", "seed", "error_x_rms", "error_x_max", "error_y_rms", "error_y_max", "wall_s", "status", "error",
          "summary"}


def _number(v: str):
    if v == "":
        return None
    try:
        f = float(v)
    except ValueError:
        return v
    return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f


def _values(rows, key):
    seen = []
    for r in rows:
        v = r.get(key)
        if v not in seen:
            seen.append(v)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in seen if v is not None)
    return sorted(seen, key=lambda v: (v is None, v)) if numeric else seen, numeric


def _label(combo: dict) -> str:
    return ", ".join(f"{k} = {v}" for k, v in combo.items()) or "all"


def _score(r) -> float:
    return max(r["error_x_max"], r["error_y_max"])


def _groups(rows, keys):
    """combination of `keys` -> rows, in first-seen order."""
    out: dict[tuple, list] = {}
    for r in rows:
        out.setdefault(tuple(r.get(k) for k in keys), []).append(r)
    return out


def analyse(out: str) -> list[str]:
    """Draw every figure; returns one line per file written (and the stability verdicts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, varied, grid = load_rows(out)
    lines = []
    if not rows:
        return ["analysis: no successful runs to draw"]
    random_opts = [k for k in varied if k not in grid]
    for key in varied:
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
        others = [k for k in grid if k != key]
        xs, numeric = _values(rows, key)
        for combo, rs in _groups(rows, others).items():
            label = _label(dict(zip(others, combo)))
            for ax, (m, title) in zip(axes.flat, METRICS):
                if key in random_opts:
                    pts = [(r[key], r[m]) for r in rs if r.get(key) is not None]
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], "o", ms=3, label=label)
                    continue
                xv, med, lo, hi = [], [], [], []
                for x in xs:
                    if x is None:  # the option was left out of these runs (a part they do not fly)
                        continue
                    vals = [r[m] for r in rs if r.get(key) == x]
                    if vals:
                        xv.append(x if numeric else xs.index(x))
                        med.append(float(np.median(vals)))
                        lo.append(min(vals))
                        hi.append(max(vals))
                line, = ax.plot(xv, med, "o-", ms=3, label=label)
                ax.fill_between(xv, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        for ax, (m, title) in zip(axes.flat, METRICS):
            _maybe_log(ax, [r[m] for r in rows])
            ax.set_title(f"tracking error, {title}")
            ax.set_ylabel("cm")
            ax.grid(alpha=0.3)
            if not numeric and key not in random_opts:
                ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        for ax in axes[1]:
            ax.set_xlabel(key)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"error against {key}: median over seeds, band = min to max")
        lines.append(_save(fig, out, f"sweep_{_safe(key)}.png"))
    many = [k for k in grid if len(_values(rows, k)[0]) > 1]
    if len(many) >= 2:
        lines.append(_heatmap(plt, rows, many[0], many[1], [k for k in grid if k not in many[:2]], out))
    lines += _stability(plt, rows, grid, out)
    plt.close("all")
    return lines


def _heatmap(plt, rows, a, b, rest, out):
    av, _ = _values(rows, a)
    bv, _ = _values(rows, b)
    groups = list(_groups(rows, rest).items())[:4]
    fig, axes = plt.subplots(len(groups), 2, figsize=(10, 3.5 * len(groups)), squeeze=False)
    for (combo, rs), row_axes in zip(groups, axes):
        for ax, m in zip(row_axes, ("error_x_max", "error_y_max")):
            z = np.full((len(bv), len(av)), np.nan)
            for i, y in enumerate(bv):
                for j, x in enumerate(av):
                    vals = [r[m] for r in rs if r.get(a) == x and r.get(b) == y]
                    if vals:
                        z[i, j] = np.median(vals)
            im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
            for i, j in itertools.product(range(len(bv)), range(len(av))):
                if math.isfinite(z[i, j]):
                    ax.text(j, i, f"{z[i, j]:.1f}", ha="center", va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(av)), [str(v) for v in av])
            ax.set_yticks(range(len(bv)), [str(v) for v in bv])
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            ax.set_title(f"{m.replace('error_', '').replace('_', ' ')} [cm], median over seeds; {_label(dict(zip(rest, combo)))}",
                         fontsize=8)
            fig.colorbar(im, ax=ax)
    fig.tight_layout()
    return _save(fig, out, f"heatmap_{_safe(a)}_{_safe(b)}.png")


def boundaries(rows, grid) -> list[dict]:
    """Per compensator and combination of the other grid options: the smallest delay at which the median (over
    seeds) max error is no smaller than PD's; None when it beats PD at every delay swept."""
    delay = next((k for k in grid if k in DELAYS), None)
    if delay is None or "controller" not in grid:
        return []
    controllers, _ = _values(rows, "controller")
    if "pd" not in controllers:
        return []
    delays, _ = _values(rows, delay)
    rest = [k for k in grid if k not in (delay, "controller")]
    out = []
    pd_rows = [r for r in rows if r.get("controller") == "pd"]
    for combo, rs in _groups([r for r in rows if r.get("controller") != "pd"], rest).items():
        # PD's runs at the same other options; an option left out of PD's runs (rct.lr, say) matches any value
        ref = [r for r in pd_rows if all(r.get(k) in (v, None) for k, v in zip(rest, combo))]
        med = {(c, d): float(np.median(v)) for c in controllers for d in delays
               if (v := [_score(r) for r in (ref if c == "pd" else rs)
                         if r.get("controller") == c and r.get(delay) == d])}
        for c in controllers:
            if c == "pd" or not any(r.get("controller") == c for r in rs):
                continue
            common = [d for d in delays if (c, d) in med and ("pd", d) in med]
            worse = [d for d in common if med[(c, d)] >= med[("pd", d)]]
            out.append({"controller": c, "others": dict(zip(rest, combo)), "delay_option": delay,
                        "boundary_s": worse[0] if worse else None, "delays": common,
                        "median_max_cm": [med[(c, d)] for d in common],
                        "pd_median_max_cm": [med[("pd", d)] for d in common]})
    return out


def _stability(plt, rows, grid, out) -> list[str]:
    found = boundaries(rows, grid)
    if not found:
        return []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    md = ["| compensator | other options | boundary: smallest delay where it no longer beats PD |", "|---|---|---|"]
    lines = []
    pd_drawn = set()
    for b in found:
        other = _label(b["others"])
        if other not in pd_drawn:
            ax.plot(b["delays"], b["pd_median_max_cm"], "k--", label=f"pd ({other})")
            pd_drawn.add(other)
        line, = ax.plot(b["delays"], b["median_max_cm"], "o-", label=f"{b['controller']} ({other})")
        verdict = (f"{b['boundary_s']:g} s" if b["boundary_s"] is not None
                   else f"none: beats PD up to {max(b['delays']):g} s")
        if b["boundary_s"] is not None:
            ax.axvline(b["boundary_s"], color=line.get_color(), ls=":", lw=1)
        md.append(f"| {b['controller']} | {other} | {verdict} |")
        lines.append(f"stability boundary of {b['controller']} ({other}): {verdict}")
    _maybe_log(ax, [v for b in found for v in b["median_max_cm"] + b["pd_median_max_cm"]])
    ax.set_xlabel(f"{found[0]['delay_option']} [s]")
    ax.set_ylabel("max tracking error (larger of x, y), median over seeds [cm]")
    ax.set_title("stability boundary: where a compensator no longer beats PD")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    lines.append(_save(fig, out, "stability.png"))
    with open(os.path.join(out, "stability.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    with open(os.path.join(out, "stability.json"), "w") as f:
        json.dump(found, f, indent=1)
    lines.append(f"wrote {os.path.join(out, 'stability.md')}")
    return lines


def _maybe_log(ax, values) -> None:
    """A log scale when the errors span more than a factor of 20 (a diverged compensator beside a working one)."""
    v = [x for x in values if isinstance(x, (int, float)) and math.isfinite(x) and x > 0]
    if v and max(v) > 20 * min(v):
        ax.set_yscale("log")


def _safe(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in key)


def _save(fig, out, name) -> str:
    path = os.path.join(out, name)
    fig.savefig(path, dpi=110)
    return f"wrote {path}"
