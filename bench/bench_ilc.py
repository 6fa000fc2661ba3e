"""Issue 20's cells: the ILC on a repeated path against the other compensators, in process.

A circle of PERIOD s flown LAPS times in a frozen wind field; per cell (method, one-way delay, link) and seed the
max error per axis in each lap. Heavy (an 800 s flight is about 25 s of CPU): run it in pieces under the lock,
each piece adding to one JSON file, then print the table and draw the figures from it:

    flock /tmp/rotorlink-heavy.lock .venv/bin/python bench/bench_ilc.py --methods ilc,rct-da --delays 0,1,3 \
        --seeds 0 --json /tmp/ilc.json
    .venv/bin/python bench/bench_ilc.py --json /tmp/ilc.json --report --figures docs/results

--disturbance names the field (default the built-in wind-field, its modes drawn from the seed); --vibration flies the paper's
vibration instead (it does not repeat per lap: the ILC must be no worse than rct-da there).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

PERIOD = 100.0
LAPS = 8
WIND = "wind-field"
PLUGIN = "tests.helpers.wind_plugin:PathWind"  # the stand-in used before wind-field was in
ORACLE = "turbulence"  # the oracle of wind-field+turbulence: the same gusts (their own seeded stream), no field


def links() -> dict:
    """The benchmark's links (services/benchmark/default.toml): lossy is 0.2 s jitter and Gilbert-Elliott loss,
    10 % of the time in the state that loses every message."""
    import tomllib

    with open(os.path.join(ROOT, "services", "benchmark", "default.toml"), "rb") as f:
        return tomllib.load(f)["links"]


def fly_cell(method: str, delay: float, link: str, seed: int, laps: int, disturbance: str,
             oracle: bool = False, sets: dict | None = None, label: str | None = None) -> dict:
    """One cell; `sets` more options (key: value), `label` the method's name in the rows (a variant of it)."""
    import services

    keywords = {"controller": method, "delay": delay, "seed": seed, "duration": PERIOD * laps,
                "disturbance_model": disturbance}
    extra = sets or {}
    sets = {"circle.period": PERIOD, **links()[link], **extra}
    if disturbance == PLUGIN:
        sets["plugin.disturbance.period"] = PERIOD
    f = services.fly("circle", set=sets, **keywords)
    s = f.series
    t = s["t"].to_numpy()
    ex, ey = (s["x_d"] - s["x"]).to_numpy(), (s["y_d"] - s["y"]).to_numpy()
    per_lap = []
    for j in range(laps):
        m = (t >= j * PERIOD) & (t < (j + 1) * PERIOD)
        per_lap.append([float(np.max(np.abs(ex[m]))) * 100, float(np.max(np.abs(ey[m]))) * 100])
    trips = [x for x in f.summary["faults"] if x["source"] == "down link" and x["what"].startswith("silent")]
    row = {"method": label or method, "delay": delay, "link": link, "seed": seed, "disturbance": disturbance,
           "lap_max_cm": per_lap, "trips": len(trips), "trips_from_lap_3": sum(x["t"] >= 2 * PERIOD for x in trips)}
    if disturbance == ORACLE and oracle:
        row["disturbance"] = "wind-field+turbulence oracle"
    ilc = f.summary.get("rct", {}).get("ilc")
    if ilc is not None:
        row["margin"] = ilc["margin"]
        row["rho"] = ilc["rho"]
        if seed == 1:
            row["map"] = ilc["map"]
    if method == "pd" and seed == 1:  # the error PD leaves along the last lap: the true rebuilt disturbance
        m = t >= (laps - 1) * PERIOD
        row["pd_last_lap"] = {"phase_s": (t[m] - (laps - 1) * PERIOD)[::5].round(3).tolist(),
                              "e": np.column_stack([ex[m], ey[m]])[::5].round(6).tolist()}
    return row


def key(r: dict) -> tuple:
    return (r["disturbance"], r["method"], r["delay"], r["link"])


def table(rows: list) -> str:
    cells: dict = {}
    for r in rows:
        cells.setdefault(key(r), []).append(r)
    out = ["| disturbance | method | delay each way | link | seeds | max x / y from lap 4 (cm) | max per lap, "
           "worse axis, worst seed (cm) | monotone | from lap 4 per seed, worse axis (cm) | failsafe trips per seed "
           "(from lap 3) |",
           "|---|---|---:|---|---:|---:|---|---|---|---|"]
    for k in sorted(cells):
        rs = sorted(cells[k], key=lambda r: r["seed"])
        laps = np.array([r["lap_max_cm"] for r in rs])  # seeds x laps x 2
        late = laps[:, 3:, :].max(axis=(0, 1))
        per_lap = laps.max(axis=(0, 2))
        floor = per_lap.min()
        mono = all(b <= a * 1.05 or b <= 1.5 * floor for a, b in zip(per_lap, per_lap[1:]))
        name = {PLUGIN: "path wind (stand-in)"}.get(k[0], k[0])
        out.append(f"| {name} | {k[1]} | {k[2]:g} s | {k[3]} | {len(rs)} | {late[0]:.2f} / {late[1]:.2f} | "
                   f"{' '.join(f'{v:.2f}' for v in per_lap)} | {'yes' if mono else 'no'} | "
                   f"{' '.join(f'{v:.1f}' for v in laps[:, 3:, :].max(axis=(1, 2)))} | {_trips(rs)} |")
    ratios = []
    for k in sorted(cells):
        o = cells.get(("wind-field+turbulence oracle", *k[1:]))
        if k[0] != "wind-field+turbulence" or o is None:
            continue
        seeds = sorted({r["seed"] for r in cells[k]} & {r["seed"] for r in o})
        late = {r["seed"]: np.array(r["lap_max_cm"])[3:].max() for r in cells[k]}
        ref = {r["seed"]: np.array(r["lap_max_cm"])[3:].max() for r in o}
        worst = max(late[s] / ref[s] for s in seeds)
        ratios.append(f"| {k[1]} | {k[2]:g} s | {k[3]} | {len(seeds)} | {worst:.2f} |")
    if ratios:
        out += ["", "| wind-field+turbulence against its oracle: method | delay each way | link | seeds | "
                "worst seed's max from lap 4 over the oracle's (worse axis) |", "|---|---:|---|---:|---:|", *ratios]
    return "\n".join(out)


def _trips(rows: list) -> str:
    """Each seed's failsafe trips and, in brackets, those from lap 3 on ("-" for rows flown before they were kept)."""
    if any("trips" not in r for r in rows):
        return "-"
    return " ".join(f"{r['trips']} ({r['trips_from_lap_3']})" for r in rows)


def _fly(args):
    return fly_cell(*args)


def figures(rows: list, out: str, disturbance: str) -> list:
    """The error per lap of every method on the clean link, and ilc's learnt maps at 0 s against PD's error along
    its last lap (the disturbance through the loop), both on `disturbance`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    written = []
    fig, ax = plt.subplots(figsize=(7, 4))
    cells: dict = {}
    for r in rows:
        if r["disturbance"] == disturbance and r["link"] == "clean":
            cells.setdefault((r["method"], r["delay"]), []).append(r)
    for (method, delay), rs in sorted(cells.items()):
        laps = np.median(np.array([r["lap_max_cm"] for r in rs]).max(axis=2), axis=0)
        ax.semilogy(np.arange(1, len(laps) + 1), laps, marker="o", label=f"{method}, {delay:g} s")
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set(xlabel="lap", ylabel="max error, worse axis, median of the seeds (cm)",
           title=f"{disturbance}: error per lap, clean link")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    path = os.path.join(out, "ilc_laps.png")
    fig.savefig(path, dpi=110)
    written.append(path)
    learnt = next((r for r in rows if r["method"] == "ilc" and r["delay"] == 1 and r["link"] == "clean"
                   and "map" in r and r["disturbance"] == disturbance), None)
    if learnt is not None and disturbance == WIND:
        ph = np.asarray(learnt["map"]["phase_s"])
        k = np.asarray(learnt["map"]["k"])
        need, force = needed(ph, learnt["seed"])
        fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for i, (a, name) in enumerate(zip(axes, "xy")):
            a.plot(ph, need[:, i] * 100, "k", lw=2, alpha=0.4, label="needed: the true force on the path, through "
                   "the loop model (-G_F F / G)")
            a.plot(ph, k[:, i] * 100, label="learnt K after 8 laps (flown)")
            a.set(ylabel=f"{name} (cm)")
            b = a.twinx()
            b.plot(ph, force[:, i], color="tab:red", lw=0.6, alpha=0.5)
            b.set_ylabel("force (m/s²)", color="tab:red", fontsize=8)
        axes[0].legend(fontsize=7, loc="upper left")
        axes[1].set(xlabel="phase along the circle (s)")
        fig.suptitle(f"ilc, wind-field seed {learnt['seed']}, 1 s each way: learnt compensation against the true force")
        fig.tight_layout()
        path = os.path.join(out, "ilc_map.png")
        fig.savefig(path, dpi=110)
        written.append(path)
    return written


def needed(phase, seed: int):
    """The compensation a helicopter exactly on the circle needs (m, per bin) and the force it meets there
    (m/s^2): the wind field along the path, through the loop model, -G_F / G, over the pass's frequencies (a
    force that pushes north needs the reference moved south)."""
    from services.api import build_options
    from services.ground.loop_model import LoopModel
    from services.ground.trajectory import Circle
    from services.plant.wind import WindField, WindFieldConfig

    opts = build_options("circle", controller="pd", set={"circle.period": PERIOD})
    model = LoopModel(opts.make_part("onboard").design, opts.onboard.kp)
    field, path = WindField(WindFieldConfig(), seed), Circle(period=PERIOD)
    force = np.array([field.at(*path.sample(t)[0][:2]) for t in phase])
    w = 2 * np.pi * np.arange(len(phase) // 2 + 1) / PERIOD
    ratio = np.array([-model.force_response(x) / model.response(x) for x in w])
    return np.fft.irfft(np.fft.rfft(force, axis=0) * ratio[:, None], n=len(phase), axis=0), force


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="ilc,rct-da,pd")
    ap.add_argument("--delays", default="0,1,3")
    ap.add_argument("--links", default="clean,lossy")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--laps", type=int, default=LAPS)
    ap.add_argument("--disturbance", default=WIND)
    ap.add_argument("--vibration", action="store_true", help="the paper's vibration instead of the wind field")
    ap.add_argument("--oracle", action="store_true", help="wind-field+turbulence's oracle: the turbulence alone")
    ap.add_argument("--set", action="append", default=[], help="key=json value for every cell, e.g. ilc.gradient=true")
    ap.add_argument("--label", default=None, help="the method's name in the rows (a variant flown with --set)")
    ap.add_argument("-j", type=int, default=1, help="flights at a time (2 at most on this machine, under the lock)")
    ap.add_argument("--json", required=True, help="results file, added to by every piece")
    ap.add_argument("--report", action="store_true", help="only print the table from --json")
    ap.add_argument("--figures", default=None, help="write the two figures into this directory")
    ap.add_argument("--doc", default=None, help="rewrite the table between <!-- ilc:start/end --> in this page")
    a = ap.parse_args(argv)
    rows = json.load(open(a.json)) if os.path.exists(a.json) else []
    if not a.report:
        dist = "vibration" if a.vibration else ORACLE if a.oracle else a.disturbance
        sets = {k: json.loads(v) for k, v in (x.split("=", 1) for x in a.set)}
        jobs = [(method, delay, link, seed, a.laps, dist, a.oracle, sets, a.label) for method in a.methods.split(",")
                for delay in (float(d) for d in a.delays.split(",")) for link in a.links.split(",")
                for seed in (int(s) for s in a.seeds.split(","))]
        from multiprocessing import Pool

        with Pool(a.j) as pool:
            for row in pool.imap(_fly, jobs):
                rows = [r for r in rows if (key(r), r["seed"]) != (key(row), row["seed"])] + [row]
                late = np.array(row["lap_max_cm"])[3:].max(axis=0)
                print(f"{row['disturbance']} {row['method']} {row['delay']:g} s {row['link']} seed {row['seed']}: "
                      f"from lap 4 {late[0]:.2f} / {late[1]:.2f} cm, failsafe trips {row['trips']}", flush=True)
                with open(a.json, "w") as f:
                    json.dump(rows, f)
    print(table(rows))
    if a.doc:
        text = open(a.doc).read()
        head, rest = text.split("<!-- ilc:start -->", 1)
        tail = rest.split("<!-- ilc:end -->", 1)[1]
        with open(a.doc, "w") as f:
            f.write(f"{head}<!-- ilc:start -->\n{table(rows)}\n<!-- ilc:end -->{tail}")
    if a.figures:
        print("\n".join(figures(rows, a.figures, "vibration" if a.vibration else a.disturbance)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
