"""`python -m services.analysis report FILE -o DIR`, `compare A B ... -o DIR` (files or run directories) and
`faults FILE -o DIR` and `sweep DIR` (the figures of a sweep, services/analysis/sweep.py)."""
from __future__ import annotations

import argparse
import json
import os
import sys

from services import usage
from services.analysis.load import load
from services.analysis.metrics import metrics


def report(path: str, out_dir: str, figures: bool = True) -> dict:
    """Write DIR/metrics.json (and the PNG figures); returns the metrics."""
    run = load(path)
    m = metrics(run)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "metrics.json"), "w") as f:
        json.dump(m, f, indent=2)
    if figures:
        from services.analysis.figures import report_figures

        m["figures"] = report_figures(run, out_dir, m["error_cm"])
    return m


def _delay(d) -> str:
    return f"{d:g}" if not isinstance(d, dict) else f"{d['up']:g}/{d['down']:g}"


def compare_table(labels: list[str], ms: list[dict]) -> str:
    rows = ["| run | scenario | controller | delay [s] | x rms [cm] | x max [cm] | y rms [cm] | y max [cm] |",
            "|---|---|---|---|---:|---:|---:|---:|"]
    for label, m in zip(labels, ms):
        e = m["error_cm"]
        rows.append(f"| {label} | {m['scenario']} | {m['controller']} | {_delay(m['delay_s'])} | "
                    f"{e['x']['rms']:.2f} | {e['x']['max']:.2f} | {e['y']['rms']:.2f} | {e['y']['max']:.2f} |")
    return "\n".join(rows) + "\n"


def compare(paths: list[str], out_dir: str, figures: bool = True) -> str:
    runs = [load(p) for p in paths]
    labels = [r.label for r in runs]
    if len(set(labels)) < len(labels):  # same file names in different dirs: fall back to the given paths
        labels = list(paths)
    table = compare_table(labels, [metrics(r) for r in runs])
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "compare.md"), "w") as f:
        f.write(table)
    if figures:
        from services.analysis.figures import compare_figures

        compare_figures(runs, labels, out_dir)
    return table


def main(argv=None) -> int:
    return usage.run(command, argv)


def command(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.analysis", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("report", help="metrics.json and figures of one run log")
    r.add_argument("file", help="run.mcap or a run directory containing it")
    r.add_argument("-o", "--out", required=True, help="output directory")
    r.add_argument("--no-figures", action="store_true")
    c = sub.add_parser("compare", help="several runs side by side: compare.md and overlaid figures")
    c.add_argument("files", nargs="+", help="run.mcap files or run directories")
    c.add_argument("-o", "--out", required=True, help="output directory")
    c.add_argument("--no-figures", action="store_true")
    pp = sub.add_parser("paper", help="fly the paper's six runs on the mesh, then the results table and figures")
    pp.add_argument("-o", "--out", required=True, help="output directory (runs go to OUT/runs/)")
    pp.add_argument("--readme", help="also replace the results block of this README")
    pp.add_argument("--reuse", action="store_true", help="analyse the runs already in OUT/runs/")
    fl = sub.add_parser("faults", help="error and C_N against time with outages and fault events, from a log")
    fl.add_argument("file", help="run.mcap or a run directory containing it")
    fl.add_argument("-o", "--out", required=True, help="output directory (faults.png, faults.json)")
    sw = sub.add_parser("sweep", help="figures of a sweep directory (python -m services.sweep): PNGs in DIR")
    sw.add_argument("dir", help="the sweep's output directory (results.jsonl or results.csv)")
    args = p.parse_args(argv)
    if args.command == "sweep":
        from services.analysis.sweep import analyse

        if not os.path.isdir(args.dir):
            raise usage.UsageError(f"{args.dir!r} is not a directory")
        if not any(os.path.isfile(os.path.join(args.dir, f)) for f in ("results.jsonl", "results.csv")):
            raise usage.UsageError(f"{args.dir!r} has no results.jsonl or results.csv (not a sweep's output)")
        for line in analyse(args.dir):
            print(line)
        return 0
    usage.out_dir(args.out, "-o")  # before the work, which may be a whole flight
    if args.command == "report":
        m = report(args.file, args.out, not args.no_figures)
        e = m["error_cm"]
        print(f"{m['scenario']} / {m['controller']} / delay {_delay(m['delay_s'])} s: x rms {e['x']['rms']:.2f} "
              f"max {e['x']['max']:.2f} cm, y rms {e['y']['rms']:.2f} max {e['y']['max']:.2f} cm; "
              f"wrote {args.out}/metrics.json")
    elif args.command == "faults":
        from services.analysis.faults import faults_figure

        print(f"wrote {faults_figure(args.file, args.out)}")
    elif args.command == "paper":
        from services.analysis.paper import paper

        paper(args.out, args.readme, args.reuse)
    else:
        print(compare(args.files, args.out, not args.no_figures), end="")
    return 0


if __name__ == "__main__":
    usage.exit_with(main())
