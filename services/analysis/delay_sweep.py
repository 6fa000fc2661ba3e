"""Max tracking error against the one-way link delay for PD, the paper's RCT and the delay-aware RCT (in-process
runs: the mesh equals them), the fraction of the no-delay improvement each keeps, and the step and circle at 1 s.

    python -m services.analysis.delay_sweep -o docs/results [--delays 0,0.5,1,2,3,4,5] [--doc docs/rct-da.md]

Writes OUT/delay_sweep.png, OUT/delay_sweep.md (the tables) and, with --doc, the block between
<!-- delay-sweep:start --> and <!-- delay-sweep:end --> of that page.
"""
from __future__ import annotations

import argparse
import os

import numpy as np

from services.docs import replace_block
from services.inprocess import run
from services.options import build

CONTROLLERS = (("pd", "PD (LQR + P)"), ("rct", "PD + RCT (paper)"), ("rct-da", "PD + RCT-DA"))
DELAYS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)


def fly(scenario: str, controller: str, delay: float, seed: int = 0) -> tuple[dict, dict]:
    return run(build({"scenario": scenario, "controller": controller, "seed": seed, "link": {"delay": delay}}))


def late_max_cm(series: dict, t_from: float) -> float:
    m = series["t"] >= t_from
    return 100 * max(float(np.max(np.abs(series[f"{a}_d"][m] - series[a][m]))) for a in "xy")


def sweep(delays=DELAYS, seed: int = 0) -> dict:
    """{controller: [(delay, x max, y max), ...]} on the circle."""
    out = {}
    for controller, _ in CONTROLLERS:
        rows = []
        for d in delays:
            e = fly("circle", controller, d, seed)[0]["error_cm"]
            rows.append((d, e["x"]["max"], e["y"]["max"]))
        out[controller] = rows
    return out


def figure(result: dict, out_dir: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for controller, label in CONTROLLERS:
        r = np.array(result[controller])
        for ax, col in zip(axs, (1, 2)):
            ax.plot(r[:, 0], r[:, col], "o-", lw=1.2, ms=4, label=label)
    for ax, axis in zip(axs, ("north x", "east y")):
        ax.set_yscale("log")
        ax.set_xlabel("one-way link delay, each way [s]")
        ax.set_title(f"circle, max {axis} error", fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axs[0].set_ylabel("max error [cm]")
    axs[0].legend(loc="best", fontsize=8)
    fig.suptitle("Max tracking error against link delay (in process, seed 0)")
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.12, top=0.86, wspace=0.08)
    path = os.path.join(out_dir, "delay_sweep.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def tables(result: dict, seed: int = 0) -> str:
    delays = [d for d, _, _ in result["pd"]]
    head = "| controller | " + " | ".join(f"{d:g} s" for d in delays) + " |"
    rows = ["Circle, max error x / y (cm) against the one-way delay:", "", head,
            "|---|" + "---:|" * len(delays)]
    for controller, label in CONTROLLERS:
        rows.append(f"| {label} | " + " | ".join(f"{x:.1f} / {y:.1f}" for _, x, y in result[controller]) + " |")
    rows += ["", "Fraction of the no-delay improvement over PD kept, (PD(d) - C(d)) / (PD(0) - C(0)), worse axis:",
             "", head, "|---|" + "---:|" * len(delays)]
    pd = result["pd"]
    for controller, label in CONTROLLERS[1:]:
        r = result[controller]
        fr = []
        for (d, px, py), (_, cx, cy) in zip(pd, r):
            f = min((px - cx) / (pd[0][1] - r[0][1]), (py - cy) / (pd[0][2] - r[0][2]))
            fr.append(f"{100 * f:.0f} %")
        rows.append(f"| {label} | " + " | ".join(fr) + " |")
    rows += ["", "At 1 s each way (max x / y, cm; and from 25 s on, ramp end + 5 s, the worse axis):", "",
             "| scenario | " + " | ".join(label for _, label in CONTROLLERS) + " |", "|---|---:|---:|---:|"]
    for scenario in ("step", "circle"):
        cells = []
        for controller, _ in CONTROLLERS:
            summary, s = fly(scenario, controller, 1.0, seed)
            e = summary["error_cm"]
            cells.append(f"{e['x']['max']:.2f} / {e['y']['max']:.2f} ({late_max_cm(s, 25.0):.2f})")
        rows.append(f"| {scenario} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


ABLATION = (("rct (the paper's)", "rct", {}),
            ("rct-da, all elements", "rct-da", {}),
            ("  without the loop model (lr 0.05, as rct)", "rct-da", {"model": False, "lr": 0.05}),
            ("  without the preview", "rct-da", {"preview": False}),
            ("  without the prediction", "rct-da", {"predict": False}),
            ("  without the path in the loop model", "rct-da", {"path_model": False}),
            ("  without the echo (the ground's record)", "rct-da", {"echo": False}),
            ("  without the C_N low-pass", "rct-da", {"lowpass_tau": 0.0}))
ABLATION_CASES = (("step, 1 s", "step", {"delay": 1.0}), ("circle, 1 s", "circle", {"delay": 1.0}),
                  ("circle, 3 s + 0.3 s jitter + 10 % loss", "circle", {"delay": 3.0, "jitter": 0.3, "loss": 10.0}),
                  ("circle, 1 s, down link out 100-108 s", "circle", {"delay": 1.0, "down": {"outages": [[100.0, 108.0]]}}))


def ablation(seed: int = 0) -> str:
    """Each element's contribution: rct-da with one element off at a time (max x / y, cm)."""
    rows = ["| variant | " + " | ".join(name for name, _, _ in ABLATION_CASES) + " |",
            "|---|" + "---:|" * len(ABLATION_CASES)]
    for label, controller, over in ABLATION:
        cells = []
        for _, scenario, link in ABLATION_CASES:
            e = run(build({"scenario": scenario, "controller": controller, "seed": seed, "link": link,
                           "rct_da": over}))[0]["error_cm"]
            cells.append(f"{e['x']['max']:.2f} / {e['y']['max']:.2f}")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.analysis.delay_sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--out", required=True)
    p.add_argument("--delays", default=",".join(f"{d:g}" for d in DELAYS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--doc", "--readme", dest="doc", help="also replace the delay-sweep block of this page")
    p.add_argument("--ablation", action="store_true", help="only the table of each element's contribution")
    args = p.parse_args(argv)
    if args.ablation:
        print(ablation(args.seed), end="")
        return 0
    os.makedirs(args.out, exist_ok=True)
    result = sweep([float(d) for d in args.delays.split(",")], args.seed)
    figure(result, args.out)
    text = tables(result, args.seed)
    with open(os.path.join(args.out, "delay_sweep.md"), "w") as f:
        f.write(text)
    print(text, end="")
    if args.doc:
        with open(args.doc) as f:
            doc = f.read()
        try:
            doc = replace_block(doc, "delay-sweep", text)
        except ValueError as exc:
            raise SystemExit(f"error: {args.doc}: {exc}") from None
        with open(args.doc, "w") as f:
            f.write(doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
