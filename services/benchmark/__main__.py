"""`python -m services.benchmark [SPEC] -o DIR [--quick] [--only DIM=a,b] [--workers N] [--resume]`

Flies the benchmark (services/benchmark/default.toml, or the dozen short cells of quick.toml with --quick; a
SPEC's top-level keys replace the default's) on dask, on the sweep machinery: first the tuning runs of each
tuned method (its main gain per delay, on the tuning scenario), then every cell with the gains picked. Rows go to
DIR/results.jsonl as they complete; --resume skips the runs already there. --only flies a part of the matrix
(e.g. --only paths=step,circle --only methods=pd), so that a long matrix is flown in pieces into one DIR; the
tables always cover every cell DIR holds. Writes DIR/results.parquet, DIR/leaderboard.md and the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from services import usage
from services.benchmark import DIMENSIONS, VARIED, cells, check, gains, load, tuning_points
from services.sweep import SpecError, row_of
from services.sweep.__main__ import JSONL, connect, done_points, execute


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.benchmark", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", nargs="?", help="benchmark spec (TOML): its keys replace the default spec's")
    p.add_argument("-o", "--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="a dozen short cells (services/benchmark/quick.toml)")
    p.add_argument("--only", action="append", default=[], metavar="DIM=a,b",
                   help=f"fly only these entries of a dimension ({', '.join(DIMENSIONS)}); repeatable")
    p.add_argument("--scheduler", help="address of a running dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: CPUs)")
    p.add_argument("--resume", action="store_true", help="skip the runs DIR already holds with status ok")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def parse_only(items: list[str]) -> dict:
    only = {}
    for item in items:
        dim, sep, names = item.partition("=")
        if not sep or not names:
            raise usage.UsageError(f"--only {item!r}: expected DIM=name[,name...]")
        only.setdefault(dim.strip(), []).extend(n.strip() for n in names.split(",") if n.strip())
    return only


def main(argv=None) -> int:
    return usage.run(benchmark, argv)


def benchmark(argv=None) -> int:
    args = parser().parse_args(argv)
    only = parse_only(args.only)
    try:
        bench = load(args.spec, args.quick, only)
        full = load(args.spec, args.quick)
        tune = tuning_points(bench)
        some = {(m, d): e.tune[1][0] for m, e in bench.methods.items() if e.tune for d in bench.delays}
        check(tune + cells(bench, some)[:: len(bench.seeds)])  # a bad cell fails before the first run
    except SpecError as exc:
        raise usage.UsageError(str(exc) if args.spec is None or repr(args.spec) in str(exc)
                               else f"{args.spec}: {exc}") from None
    if args.workers is not None and args.workers < 1:
        raise usage.UsageError("--workers must be >= 1")
    usage.out_dir(args.out, "-o")
    jsonl = os.path.join(args.out, JSONL)
    if not args.resume and os.path.exists(jsonl):
        os.remove(jsonl)  # a fresh benchmark: earlier results in DIR are replaced
    for line in bench.skipped:
        print(line, file=sys.stderr)
    with open(jsonl, "a") as f, _Client(args) as client:
        def on_row(p, result):
            f.write(json.dumps(row_of(p, result, list(VARIED))) + "\n")
            f.flush()

        for phase in ("tune", "bench"):
            done = done_points(args.out)
            pts = tune if phase == "tune" else cells(bench, gains(bench, done))
            todo = [p for p in pts if done.get(p.id, {}).get("status") != "ok"]
            try:
                check(todo)
            except SpecError as exc:
                raise usage.UsageError(str(exc)) from None
            print(f"benchmark {phase}: {len(pts)} runs, {len(pts) - len(todo)} already done, {len(todo)} to run",
                  file=sys.stderr)
            if todo:
                try:
                    execute(client.get(), todo, os.path.abspath(args.out), on_row, args.quiet, laps=True)
                except KeyboardInterrupt:
                    print("interrupted: the rows so far are in results.jsonl (--resume continues)", file=sys.stderr)
                    return 130
    return write_outputs(full, args.out, args.no_figures, args.workers or os.cpu_count() or 1,
                         "Benchmark leaderboard (--quick)" if args.quick else "Benchmark leaderboard")


def write_outputs(bench, out: str, no_figures: bool, workers: int, title: str) -> int:
    """results.parquet, leaderboard.md and the figures, from every run of `bench` that DIR holds."""
    from services.benchmark import figures, tables

    rows = done_points(out)
    df = tables.frame(tuning_points(bench) + cells(bench, gains(bench, rows)), rows)
    written = [tables.write_parquet(df, out), tables.leaderboard(bench, df, out, title, workers)]
    if not no_figures:
        written += figures.draw(df[df.phase == "bench"], out)
    failed = df[df.status != "ok"]
    print(f"wrote {', '.join(written)}: {len(df)} runs, {len(failed)} failed", file=sys.stderr)
    for _, r in failed.head(5).iterrows():
        print(f"  failed {r.point} ({r.method}, {r.path}, {r.delay:g} s, seed {r.seed}): {r.error}", file=sys.stderr)
    return 1 if len(failed) else 0


class _Client:
    """The dask client, connected when first needed (a --resume with nothing left to fly starts none)."""

    def __init__(self, args):
        self.args, self.ctx, self.client = args, None, None

    def get(self):
        if self.client is None:
            self.ctx = connect(self.args.scheduler, self.args.workers)
            self.client = self.ctx.__enter__()
        return self.client

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.ctx is not None:
            self.ctx.__exit__(*exc)


if __name__ == "__main__":
    usage.exit_with(main())
