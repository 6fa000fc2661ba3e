"""Parameter sweeps: a study spec (TOML) expanded into points, each point one run, rows of results.

SPEC.toml:

    scenario = "circle"            # any path (services/parts.py)
    seeds = [0, 1, 2]              # every point is flown once per seed
    [base]                         # any run option (services/options.py), dotted or as tables
    duration = 400.0
    [grid]                         # dotted option -> list of values; the sweep is their product
    controller = ["pd", "rct"]
    "link.delay" = [0.0, 0.5, 1.0]
    [random]                       # optional: dotted option -> distribution, `samples` draws (seeded by `seed`)
    samples = 8
    seed = 0
    "disturbance.freq" = {uniform = [0.01, 0.1]}   # also loguniform = [a, b], normal = [mean, sd],
                                                   # randint = [a, b] (both included), choice = [v, ...]

Points are grid combination x random draw x seed. A point's options that belong to a part it does not fly (say
`rct.lr` at a `pd` point) are left out of that point, and its row shows them empty (points that become the same
run are flown once); everything else that is bad fails before the first run, naming the point and the option.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import traceback
from dataclasses import dataclass, field

import numpy as np

from services import parts
from services.options import OptionError, RunOptions, build, load_toml, merge, set_path
from services.usage import UsageError

SPEC_KEYS = ("scenario", "seeds", "base", "grid", "random")
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "randint", "choice")
METRICS = ("error_x_rms", "error_x_max", "error_y_rms", "error_y_max")  # cm, from the run's summary
FIXED = ("point", "seed", *METRICS, "wall_s", "status", "error", "summary")


class SpecError(UsageError, ValueError):
    """A bad study spec; the message names the key."""


@dataclass(frozen=True)
class Point:
    varied: dict  # dotted option -> value (grid and random), in spec order
    seed: int
    tree: dict  # the run's full options tree
    dropped: tuple = ()  # varied options left out: they belong to a part this point does not fly

    @property
    def id(self) -> str:
        """Names the run by its options (the mode aside: in process and mesh are bit-identical), so --resume
        flies again what a changed spec changed."""
        tree = {k: v for k, v in self.tree.items() if k != "mode"}
        text = json.dumps(tree, sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:12]


@dataclass
class Spec:
    scenario: str
    seeds: list
    base: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    samples: int = 0
    random_seed: int = 0

    @property
    def varied(self) -> list[str]:
        return [*self.grid, *self.random]


def load_spec(path: str) -> Spec:
    try:
        return parse_spec(load_toml(path, "spec"))
    except OptionError as exc:
        raise SpecError(str(exc)) from None


def parse_spec(raw: dict) -> Spec:
    unknown = sorted(set(raw) - set(SPEC_KEYS))
    if unknown:
        raise SpecError(f"unknown key(s) {', '.join(unknown)}; a spec has {', '.join(SPEC_KEYS)}")
    if not isinstance(raw.get("scenario"), str):
        raise SpecError("scenario: required, a path name (e.g. \"circle\")")
    seeds = raw.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                                                           and s >= 0 for s in seeds):
        raise SpecError(f"seeds: must be a non-empty list of non-negative integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"seeds: repeated seed in {seeds}")
    base = raw.get("base", {})
    if not isinstance(base, dict):
        raise SpecError("base: must be a table of run options")
    tree = {}
    for k, v in base.items():  # dotted keys ("link.delay" = 1.0) and tables ([base.rct]) alike
        if isinstance(v, dict) and "." not in k:
            tree = merge(tree, {k: v})
        else:
            set_path(tree, k, v)
    for k in ("seed", "scenario"):
        if k in tree:
            raise SpecError(f"base.{k}: give it at the top of the spec ({'seeds' if k == 'seed' else k} = ...)")
    grid = raw.get("grid", {})
    if not isinstance(grid, dict):
        raise SpecError("grid: must be a table of option = [values]")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SpecError(f"grid.{k}: must be a non-empty list of values, got {v!r}")
        if k == "seed":
            raise SpecError("grid.seed: use seeds = [...]")
    rnd = dict(raw.get("random", {}))
    if not isinstance(raw.get("random", {}), dict):
        raise SpecError("random: must be a table")
    samples = rnd.pop("samples", 0 if not rnd else None)
    random_seed = rnd.pop("seed", 0)
    if rnd and (isinstance(samples, bool) or not isinstance(samples, int) or samples < 1):
        raise SpecError(f"random.samples: must be an integer >= 1, got {samples!r}")
    for k, d in rnd.items():
        if k in grid:
            raise SpecError(f"random.{k}: also in [grid]")
        _check_distribution(k, d)
    return Spec(raw["scenario"], seeds, tree, grid, rnd, samples or 0, random_seed)


def _check_distribution(key: str, d) -> None:
    if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in DISTRIBUTIONS:
        raise SpecError(f"random.{key}: must be one of {{{' | '.join(f'{n} = [...]' for n in DISTRIBUTIONS)}}}, "
                        f"got {d!r}")
    (name, args), = d.items()
    if not isinstance(args, list) or (name != "choice" and len(args) != 2) or not args:
        raise SpecError(f"random.{key}: {name} takes {'a list of values' if name == 'choice' else '[a, b]'}")
    if name != "choice" and not all(isinstance(a, (int, float)) and math.isfinite(a) for a in args):
        raise SpecError(f"random.{key}: {name} bounds must be finite numbers, got {args}")
    if name in ("uniform", "loguniform", "randint") and args[0] > args[1]:
        raise SpecError(f"random.{key}: {name} needs a <= b, got {args}")
    if name == "loguniform" and args[0] <= 0:
        raise SpecError(f"random.{key}: loguniform needs a > 0, got {args}")
    if name == "normal" and args[1] < 0:
        raise SpecError(f"random.{key}: normal needs sd >= 0, got {args}")


def draws(spec: Spec) -> list[dict]:
    """The random draws, one dict per sample, from their own seeded stream (the same for every grid point)."""
    if not spec.random:
        return [{}]
    gen = np.random.default_rng(spec.random_seed)
    out = []
    for _ in range(spec.samples):
        row = {}
        for k, d in spec.random.items():
            (name, a), = d.items()
            if name == "uniform":
                row[k] = float(gen.uniform(a[0], a[1]))
            elif name == "loguniform":
                row[k] = float(math.exp(gen.uniform(math.log(a[0]), math.log(a[1]))))
            elif name == "normal":
                row[k] = float(gen.normal(a[0], a[1]))
            elif name == "randint":
                row[k] = int(gen.integers(int(a[0]), int(a[1]), endpoint=True))
            else:
                row[k] = a[int(gen.integers(0, len(a)))]
        out.append(row)
    return out


def points(spec: Spec, mesh: bool = False) -> list[Point]:
    """Every point of the study, validated: a bad option raises SpecError naming the point and the option."""
    keys = list(spec.grid)
    out = []
    for combo in itertools.product(*(spec.grid[k] for k in keys)):
        for draw in draws(spec):
            varied = {**dict(zip(keys, combo)), **draw}
            for seed in spec.seeds:
                tree = copy.deepcopy(spec.base)
                tree["scenario"] = spec.scenario
                for k, v in varied.items():
                    set_path(tree, k, v)
                tree["seed"] = seed
                tree["mode"] = "mesh" if mesh else "in-process"
                tree, dropped = prune(tree, varied)
                p = Point(varied, seed, tree, dropped)
                try:
                    build(tree)
                except OptionError as exc:
                    where = ", ".join(f"{k} = {v!r}" for k, v in varied.items()) or "base"
                    raise SpecError(f"point ({where}, seed {seed}): {exc}") from None
                out.append(p)
    unique = {}
    for p in out:  # e.g. the pd points of a grid over rct.lr: the same run, flown once
        unique.setdefault(p.id, p)
    return list(unique.values())


def prune(tree: dict, varied: dict) -> tuple[dict, tuple]:
    """Leave out the option tables of parts this point does not fly; returns the tree and the varied options so
    left out."""
    dropped = []
    for kind, option in parts.KINDS.items():
        try:
            chosen = parts.resolve(kind, tree.get(option, _default(option)))
        except parts.PartError:
            continue  # build() reports it
        others = [t for t in parts.tables(kind) if t not in {p.table for p in chosen.members}]
        if not chosen.plugin:
            others.append(f"plugin.{kind}")
        for table in others:
            head, *rest = table.split(".")
            node = tree
            for name in [head, *rest][:-1]:
                node = node.get(name, {}) if isinstance(node, dict) else {}
            leaf = [head, *rest][-1]
            if isinstance(node, dict) and leaf in node:
                del node[leaf]
                dropped += [k for k in varied if k == table or k.startswith(table + ".")]
    return tree, tuple(dropped)


def _default(option: str):
    return next(f.default for f in dataclasses.fields(RunOptions) if f.name == option)


# ----------------------------------------------------------------------------------------------- one run

def run_point(tree: dict, out_dir: str | None = None, laps: bool = False) -> dict:
    """Fly one point (in process, or on the mesh when tree["mode"] == "mesh", in out_dir); never raises: a
    failing run comes back with status "error" and the reason. Runs on a dask worker. `laps`: also the error
    per lap of a path with a `period` (lap_x_max, lap_x_rms, lap_y_max, lap_y_rms: lists in cm)."""
    from services.clock import wall_seconds

    t0 = wall_seconds()
    try:
        opts = build(tree)
        if opts.mode == "mesh":
            from services.mesh_run import run_mesh
            from services.outputs import write_run

            summary, series = run_mesh(opts, out_dir, quiet=True)
            write_run(out_dir, summary, series)
        else:
            from services.inprocess import run

            summary, series = run(opts)
        e = summary["error_cm"]
        return {"error_x_rms": e["x"]["rms"], "error_x_max": e["x"]["max"], "error_y_rms": e["y"]["rms"],
                "error_y_max": e["y"]["max"], **(lap_errors(series, opts.path) if laps else {}),
                "wall_s": wall_seconds() - t0, "status": "ok", "error": "",
                "summary": json.dumps(summary, default=_jsonable)}
    except BaseException as exc:  # noqa: BLE001 - a failing point is a result, not the end of the sweep
        if isinstance(exc, KeyboardInterrupt):
            raise
        last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" ({os.path.basename(last.filename)}:{last.lineno})" if last else ""
        return {**{m: math.nan for m in METRICS}, "wall_s": wall_seconds() - t0, "status": "error",
                "error": f"{type(exc).__name__}: {exc}{where}", "summary": ""}


def lap_errors(series: dict, path) -> dict:
    """Max and rms tracking error (cm) per axis in each lap [i P, (i + 1) P) of a path with a `period` P (s),
    the last one possibly partial; empty lists for a path without one."""
    from services.metrics import tracking_error

    out = {f"lap_{a}_{m}": [] for a in "xy" for m in ("max", "rms")}
    period = getattr(path, "period", None)
    if not period:
        return out
    t = np.asarray(series["t"])
    lap = np.floor(t / period + 1e-9).astype(int)
    desired = np.column_stack([series["x_d"], series["y_d"]])
    actual = np.column_stack([series["x"], series["y"]])
    for i in range(int(lap[-1]) + 1):
        e = tracking_error(desired[lap == i], actual[lap == i])
        for a in "xy":
            for m in ("max", "rms"):
                out[f"lap_{a}_{m}"].append(e[a][m])
    return out


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def row_of(point: Point, result: dict, varied: list[str]) -> dict:
    row = {"point": point.id}
    for k in varied:
        row[k] = None if k in point.dropped or k not in point.varied else point.varied[k]
    row["seed"] = point.seed
    row.update(result)
    return row
