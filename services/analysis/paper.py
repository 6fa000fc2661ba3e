"""`python -m services.analysis paper -o DIR`: the paper's experiments, flown on the mesh and analysed from MCAP.

Runs step and circle x {PD, RCT without delay, RCT with 1 s each way} as mesh runs (sim clock, logger on),
then, from each run's run.mcap only: DIR/results.md (the table, beside the paper's figures) and the figures a
reader of the paper expects: the step response, x and y error against time, the x-y circle against the desired
one. With --readme FILE the table replaces the block between the results markers in FILE.
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from services.analysis.load import load  # noqa: E402
from services.analysis.metrics import metrics  # noqa: E402

RUNS = (("pd", "pd", 0.0), ("rct", "rct", 0.0), ("rct-1s", "rct", 1.0))
PAPER = {  # Eom & Jung 2005, §5 (docs/model.md §5): what the text says of each case
    ("circle", "pd"): "≈ 15 / ≈ 10",
    ("circle", "rct"): "≈ 4 / < 1",
    ("circle", "rct-1s"): "between the two",
    ("step", "pd"): "oscillates (Fig. 8)",
    ("step", "rct"): "≈ 0 (Fig. 11)",
    ("step", "rct-1s"): "worse than no delay (Fig. 13)",
}
MARK_START, MARK_END = "<!-- results:start -->", "<!-- results:end -->"


def fly(out_dir: str, seed: int = 0) -> dict[str, str]:
    """The six mesh runs; returns name -> run directory."""
    from services.mesh_run import run_mesh
    from services.options import build

    dirs = {}
    for scenario in ("step", "circle"):
        for name, controller, delay in RUNS:
            d = os.path.join(out_dir, "runs", f"{scenario}-{name}")
            opts = build({"scenario": scenario, "controller": controller, "seed": seed, "mode": "mesh",
                          "out": d, "link": {"delay": delay}})
            summary, _ = run_mesh(opts, d, quiet=True)
            print(f"  {scenario}-{name}: {summary['sim_s']:.0f} s simulated in {summary['wall_s']:.1f} s")
            dirs[f"{scenario}-{name}"] = d
    return dirs


def table(rows: list[tuple[str, str, dict]]) -> str:
    out = ["| scenario | controller | link delay | x rms | x max | y rms | y max | paper (x / y max, cm) |",
           "|---|---|---|---:|---:|---:|---:|---|"]
    for scenario, name, m in rows:
        e = m["error_cm"]
        delay = m["delay_s"] if not isinstance(m["delay_s"], dict) else m["delay_s"]["up"]
        ctl = {"pd": "PD (LQR + P)", "rct": "PD + RCT", "rct-1s": "PD + RCT"}[name]
        out.append(f"| {scenario} | {ctl} | {delay:g} s | {e['x']['rms']:.2f} | {e['x']['max']:.2f} | "
                   f"{e['y']['rms']:.2f} | {e['y']['max']:.2f} | {PAPER[(scenario, name)]} |")
    return "\n".join(out) + "\n"


def figures(runs: dict, out_dir: str) -> list[str]:
    names = [n for n, _, _ in RUNS]
    labels = {"pd": "PD", "rct": "PD + RCT, no delay", "rct-1s": "PD + RCT, 1 s delay"}
    files = []
    # Step response (Figs. 8, 10, 12) and its error (Figs. 9, 11, 13).
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    first = runs[f"step-{names[0]}"]
    a0.plot(first.t, first.xy_d[:, 0], "k--", lw=1, label="desired")
    for n in names:
        r = runs[f"step-{n}"]
        a0.plot(r.t, r.xy[:, 0], lw=1, label=labels[n])
        a1.plot(r.t, (r.xy_d[:, 0] - r.xy[:, 0]) * 100, lw=1, label=labels[n])
    a0.set_ylabel("north x [m]")
    a1.set_ylabel("x error [cm]")
    a1.set_xlabel("time [s]")
    for a in (a0, a1):
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    fig.suptitle("Step: 1.5 m at 0.1 m/s, then hover")
    files.append(_save(fig, out_dir, "step.png"))
    # Circle: x-y paths (Figs. 14, 16, 18) and x, y error against time (Figs. 15, 17, 19).
    fig, axs = plt.subplots(1, 3, figsize=(15, 5.2))
    for ax, n in zip(axs, names):
        r = runs[f"circle-{n}"]
        ax.plot(r.xy_d[:, 1], r.xy_d[:, 0], "k--", lw=1, label="desired")
        ax.plot(r.xy[:, 1], r.xy[:, 0], lw=1, label="helicopter")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(labels[n], fontsize=10)
        ax.set_xlabel("east y [m]")
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("north x [m]")
    axs[0].legend(loc="best", fontsize=8)
    fig.suptitle("Circle: 1.5 m diameter, 400 s per lap (top view)")
    files.append(_save(fig, out_dir, "circle_path.png"))
    fig, axs = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for n in names:
        r = runs[f"circle-{n}"]
        for i, ax in enumerate(axs):
            ax.plot(r.t, (r.xy_d[:, i] - r.xy[:, i]) * 100, lw=1, label=labels[n])
    for ax, axis in zip(axs, "xy"):
        ax.set_ylabel(f"{axis} error [cm]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle("Circle: tracking error (desired - actual)")
    files.append(_save(fig, out_dir, "circle_error.png"))
    return files


def _save(fig, out_dir, name) -> str:
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def paper(out_dir: str, readme: str | None = None, reuse: bool = False) -> str:
    os.makedirs(out_dir, exist_ok=True)
    if reuse:
        dirs = {f"{s}-{n}": os.path.join(out_dir, "runs", f"{s}-{n}") for s in ("step", "circle") for n, _, _ in RUNS}
    else:
        dirs = fly(out_dir)
    runs = {k: load(d) for k, d in dirs.items()}
    rows = [(s, n, metrics(runs[f"{s}-{n}"])) for s in ("step", "circle") for n, _, _ in RUNS]
    text = table(rows)
    files = figures(runs, out_dir)
    with open(os.path.join(out_dir, "results.md"), "w") as f:
        f.write("Tracking error in cm, from the runs' MCAP logs (`python -m services.analysis paper`).\n\n" + text)
    if readme:
        _splice(readme, text)
    print(text, end="")
    print("figures: " + ", ".join(files))
    return text


def _splice(readme: str, text: str) -> None:
    with open(readme) as f:
        doc = f.read()
    start, end = doc.find(MARK_START), doc.find(MARK_END)
    if start < 0 or end < start:
        raise ValueError(f"{readme}: no {MARK_START} ... {MARK_END} block to replace")
    with open(readme, "w") as f:
        f.write(doc[:start + len(MARK_START)] + "\n" + text + doc[end:])
