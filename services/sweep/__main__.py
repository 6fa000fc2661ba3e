"""`python -m services.sweep SPEC.toml -o DIR [--scheduler ADDR] [--workers N] [--mesh] [--resume]`

Runs every point of the study (services/sweep/__init__.py) on dask.distributed: a LocalCluster of --workers
processes by default, or the scheduler at --scheduler (tcp://host:8786; its workers must have the project and
any plug-in importable). Each point flies in process (bit-identical to the mesh) unless --mesh, which flies each
on the mesh in DIR/runs/<point>/. Rows go to DIR/results.jsonl as they complete, then DIR/results.csv and
DIR/results.parquet; a failing point is recorded with its error; --resume skips the points already done (status
ok). At the end the figures of `python -m services.analysis sweep DIR` are drawn.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import shutil
import sys

from services import usage
from services.sweep import FIXED, Point, SpecError, load_spec, points, row_of, run_point

JSONL, CSV, PARQUET = "results.jsonl", "results.csv", "results.parquet"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help="study spec (TOML): scenario, seeds, [base], [grid], [random]")
    p.add_argument("-o", "--out", required=True, help="output directory")
    p.add_argument("--scheduler", help="address of a running dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: CPUs)")
    p.add_argument("--mesh", action="store_true", help="fly each point on the mesh instead of in process")
    p.add_argument("--resume", action="store_true", help="skip the points DIR already holds with status ok")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def done_points(out: str) -> dict[str, dict]:
    """Point id -> row, from DIR/results.jsonl (the last row of each point wins)."""
    rows = {}
    path = os.path.join(out, JSONL)
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                line = line.strip()
                if line:
                    try:
                        row = json.loads(line)
                    except json.JSONDecodeError:
                        continue  # a line cut by an interrupted sweep
                    rows[row["point"]] = row
    return rows


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int | None):
    """A dask Client: of the scheduler at `scheduler`, else of a LocalCluster of `workers` processes (closed after)."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="20s") as client:
            yield client
        return
    with LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:  # any free port
        yield client


def execute(client, todo: list[Point], out: str, on_row, quiet: bool, laps: bool = False) -> None:
    """Run the points on dask; `on_row(point, result)` as each completes (in completion order). `laps`: the
    results hold the error per lap too (run_point)."""
    from distributed import as_completed

    by_key = {}
    futures = []
    for p in todo:
        run_dir = os.path.join(out, "runs", p.id)
        fut = client.submit(run_point, p.tree, run_dir, laps, key=f"rotorlink-point-{p.id}", pure=False)
        by_key[fut.key] = p
        futures.append(fut)
    with _progress(len(todo), quiet) as advance:
        for fut in as_completed(futures):
            p = by_key[fut.key]
            try:
                result = fut.result()
            except Exception as exc:  # the worker died or could not unpickle: still a row
                result = {"status": "error", "error": f"{type(exc).__name__}: {exc}", "summary": ""}
            on_row(p, result)
            advance(result.get("status") == "ok")


class _progress:
    def __init__(self, total: int, quiet: bool):
        self.total, self.quiet = total, quiet
        self.failed = 0

    def __enter__(self):
        if self.quiet:
            return lambda ok: None
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[f]}"),
                            TimeRemainingColumn(), console=Console(stderr=True))
        self.bar.__enter__()
        self.task = self.bar.add_task("sweep", total=self.total, f="")

        def advance(ok: bool):
            self.failed += not ok
            self.bar.update(self.task, advance=1, f=f"{self.failed} failed" if self.failed else "")
        return advance

    def __exit__(self, *exc):
        if not self.quiet:
            self.bar.__exit__(*exc)


def write_tables(out: str, rows: list[dict], varied: list[str]) -> None:
    """DIR/results.csv and DIR/results.parquet, one row per run, in point order."""
    columns = ["point", *varied, *FIXED[1:]]
    with open(os.path.join(out, CSV), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = {}
    for k in columns:
        values = [r.get(k) for r in rows]
        try:
            data[k] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds (a number and a name): as text
            data[k] = pa.array([None if v is None else str(v) for v in values])
    pq.write_table(pa.table(data), os.path.join(out, PARQUET))


def main(argv=None) -> int:
    return usage.run(sweep, argv)


def sweep(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        spec = load_spec(args.spec)
        pts = points(spec, mesh=args.mesh)
    except SpecError as exc:  # named once: a file that cannot be read names itself
        raise usage.UsageError(str(exc) if repr(args.spec) in str(exc) else f"{args.spec}: {exc}") from None
    if args.workers is not None and args.workers < 1:
        raise usage.UsageError("--workers must be >= 1")
    usage.out_dir(args.out, "-o")
    jsonl = os.path.join(args.out, JSONL)
    done = done_points(args.out) if args.resume else {}
    if not args.resume and os.path.exists(jsonl):
        os.remove(jsonl)  # a fresh sweep: earlier results in DIR are replaced
    shutil.copyfile(args.spec, os.path.join(args.out, "spec.toml"))
    with open(os.path.join(args.out, "spec.json"), "w") as f:
        json.dump({"varied": spec.varied, "grid": list(spec.grid), "seeds": spec.seeds, "scenario": spec.scenario},
                  f, indent=1)
    todo = [p for p in pts if done.get(p.id, {}).get("status") != "ok"]
    skipped = len(pts) - len(todo)
    print(f"sweep: {len(pts)} runs ({len(spec.seeds)} seeds), {skipped} already done, {len(todo)} to run"
          + (" on the mesh" if args.mesh else ""), file=sys.stderr)
    varied = spec.varied
    with open(jsonl, "a") as f:
        def on_row(p, result):
            f.write(json.dumps(row_of(p, result, varied)) + "\n")
            f.flush()
        if todo:
            try:
                with connect(args.scheduler, args.workers) as client:
                    execute(client, todo, os.path.abspath(args.out), on_row, args.quiet)
            except KeyboardInterrupt:
                print("interrupted: the rows so far are in results.jsonl (--resume continues)", file=sys.stderr)
                return 130
    rows_by_id = done_points(args.out)
    rows = [rows_by_id[p.id] for p in pts if p.id in rows_by_id]
    write_tables(args.out, rows, varied)
    failed = [r for r in rows if r["status"] != "ok"]
    print(f"wrote {args.out}/{CSV}, {args.out}/{PARQUET}: {len(rows)} rows, {len(failed)} failed", file=sys.stderr)
    for r in failed[:5]:
        print(f"  failed {r['point']}: {r['error']}", file=sys.stderr)
    if not args.no_figures and rows:
        from services.analysis.sweep import analyse

        for line in analyse(args.out):
            print(line, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    usage.exit_with(main())
