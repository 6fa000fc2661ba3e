"""The benchmark: methods x paths x disturbances x one-way delays x links x sensors x seeds, on the sweep machinery.

A spec (TOML) declares each dimension as data, an entry per line: a name and the run options it sets
(services/benchmark/default.toml is the full matrix, quick.toml the test suite's dozen cells). A user's SPEC
replaces the default's top-level keys it gives (`delays = [1.0]` alone flies the default matrix at 1 s). The
entries' own keys: `tune = {key, values}` (a method's main gain, picked per delay on the [tuning] scenario by the
larger of x and y max, then flown on the benchmark's seeds) and `pending = "why"` (a part not built yet: skipped, with that message, until it is registered).

Every cell is a sweep Point (services/sweep), so its id names its options and --resume skips what is done.
"""
from __future__ import annotations

import copy
import itertools
import math
import os
import shlex
import tomllib
from dataclasses import dataclass, field

from services import parts
from services.options import OptionError, build, load_toml, set_path
from services.sweep import Point, SpecError

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT, QUICK = os.path.join(HERE, "default.toml"), os.path.join(HERE, "quick.toml")
DIMENSIONS = {"methods": "method", "paths": "path", "disturbances": "disturbance", "links": "link",
              "sensors": "sensing"}  # a spec's table -> the column of a row
SCENARIO = ("path", "disturbance", "link", "sensing")  # what a leaderboard table is per
SPEC_KEYS = ("seeds", "delays", "tuning", *DIMENSIONS)
ENTRY_KEYS = ("tune", "pending")  # an entry's keys that are not run options
TUNING_KEYS = (*SCENARIO, "seed")
VARIED = ("phase", "method", *SCENARIO, "delay", "gain_key", "gain")  # a row's own columns


@dataclass(frozen=True)
class Entry:
    name: str
    options: dict  # dotted run option -> value
    tune: tuple | None = None  # (option, candidate values)
    pending: str = ""


@dataclass
class Bench:
    seeds: list
    delays: list
    tuning: dict
    methods: dict  # name -> Entry, for each dimension
    paths: dict
    disturbances: dict
    links: dict
    sensors: dict
    skipped: list = field(default_factory=list)  # one line per pending entry left out
    declared: dict = field(default_factory=dict)  # dimension -> every flyable entry (--only aside)

    def dimension(self, name: str) -> dict:
        return getattr(self, name)


# ----------------------------------------------------------------------------------------------- the spec

def load(spec: str | None = None, quick: bool = False, only: dict | None = None) -> Bench:
    """The benchmark of the default (or quick) spec with `spec`'s top-level keys over it; `only`: dimension ->
    names to fly (the others stay declared: the tuning scenario may name them). SpecError names the key."""
    raw = _toml(QUICK if quick else DEFAULT, "the default spec")
    if spec is not None:
        try:
            raw.update(load_toml(spec, "spec"))
        except OptionError as exc:
            raise SpecError(str(exc)) from None
    return parse(raw, only or {})


def _toml(path: str, what: str) -> dict:
    with open(path, "rb") as f:
        try:
            return tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"{what} {path!r} is not valid TOML: {exc}") from None


def parse(raw: dict, only: dict) -> Bench:
    unknown = sorted(set(raw) - set(SPEC_KEYS))
    if unknown:
        raise SpecError(f"unknown key(s) {', '.join(unknown)}; a benchmark spec has {', '.join(SPEC_KEYS)}")
    seeds = raw.get("seeds")
    if not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise SpecError(f"seeds: must be a list of distinct non-negative integers, got {seeds!r}")
    delays = raw.get("delays")
    if not isinstance(delays, list) or not delays or not all(
            isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d) and d >= 0 for d in delays):
        raise SpecError(f"delays: must be a list of one-way delays in s (>= 0), got {delays!r}")
    dims = {}
    for dim in DIMENSIONS:
        table = raw.get(dim)
        if not isinstance(table, dict) or not table:
            raise SpecError(f"{dim}: must be a table of name = {{run options}}, with at least one entry")
        dims[dim] = {name: _entry(dim, name, value) for name, value in table.items()}
    for dim in only:
        if dim not in DIMENSIONS:
            raise SpecError(f"--only {dim}: not a dimension; one of {', '.join(DIMENSIONS)}")
        missing = [n for n in only[dim] if n not in dims[dim]]
        if missing:
            raise SpecError(f"--only {dim}: unknown {', '.join(missing)}; declared: {', '.join(dims[dim])}")
    skipped = []
    for dim, table in dims.items():
        for name, e in list(table.items()):
            why = _unavailable(e)
            if why and not e.pending:
                raise SpecError(f"{dim}.{name}: {why}")
            if why:
                skipped.append(f"{dim}.{name}: skipped, {e.pending} is not on this branch yet")
                del table[name]
        if not table:
            raise SpecError(f"{dim}: nothing left to fly ({'; '.join(skipped)})")
    tuning = raw.get("tuning")
    if not isinstance(tuning, dict) or sorted(tuning) != sorted(TUNING_KEYS):
        raise SpecError(f"tuning: must be a table with exactly {', '.join(TUNING_KEYS)}, got {tuning!r}")
    for dim, key in DIMENSIONS.items():
        if key in SCENARIO and tuning[key] not in dims[dim]:
            raise SpecError(f"tuning.{key}: {tuning[key]!r} is not one of the declared {dim} "
                            f"({', '.join(dims[dim])})")
    if isinstance(tuning["seed"], bool) or not isinstance(tuning["seed"], int) or tuning["seed"] < 0:
        raise SpecError(f"tuning.seed: must be a non-negative integer, got {tuning['seed']!r}")
    bench = Bench([int(s) for s in seeds], [float(d) for d in delays], tuning, **dims, skipped=skipped)
    bench.declared = {dim: dict(table) for dim, table in dims.items()}
    for dim, names in only.items():  # the tuning scenario's entries stay declared
        for name in [n for n in dims[dim] if n not in names]:
            del dims[dim][name]
        if not dims[dim]:
            raise SpecError(f"--only {dim}: nothing left to fly ({'; '.join(bench.skipped)})")
    return bench


def _entry(dim: str, name: str, value) -> Entry:
    where = f"{dim}.{name}"
    if not isinstance(value, dict):
        raise SpecError(f"{where}: must be a table of run options, got {value!r}")
    options = {k: v for k, v in value.items() if k not in ENTRY_KEYS}
    for k in options:
        if k in ("seed", "mode", "out") or k == "link.delay" or (k == "link" and "delay" in options[k]):
            raise SpecError(f"{where}.{k}: set by the benchmark (seeds, delays), not by an entry")
    if dim != "methods" and "tune" in value:
        raise SpecError(f"{where}.tune: only a method has a tuned gain")
    tune = value.get("tune")
    if tune is not None:
        if not isinstance(tune, dict) or sorted(tune) != ["key", "values"] or not isinstance(tune["key"], str) \
                or not isinstance(tune["values"], list) or not tune["values"]:
            raise SpecError(f"{where}.tune: must be {{key = \"option\", values = [...]}}, got {tune!r}")
        for v in tune["values"]:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SpecError(f"{where}.tune.values: a gain must be a non-negative number, got {v!r}")
        tune = (tune["key"], tuple(tune["values"]))
    pending = value.get("pending", "")
    if not isinstance(pending, str):
        raise SpecError(f"{where}.pending: must be a sentence, got {pending!r}")
    return Entry(name, options, tune, pending)


def _unavailable(e: Entry) -> str:
    """Why the entry's parts cannot be flown ("" when they can)."""
    for kind, option in parts.KINDS.items():
        if option in e.options:
            try:
                parts.resolve(kind, e.options[option])
            except parts.PartError as exc:
                return str(exc)
    return ""


# ----------------------------------------------------------------------------------------------- the cells

def tree_of(bench: Bench, varied: dict, seed: int) -> dict:
    """The run options of one cell (in process): each dimension's entry, the tuned gain, the delay, the seed."""
    tree = {}
    d = bench.declared
    for dim in ("paths", "disturbances", "links", "sensors", "methods"):
        entry = d[dim][varied[DIMENSIONS[dim]]]
        for k, v in entry.options.items():
            if isinstance(v, dict):
                for kk, vv in _leaves(v, k):
                    set_path(tree, kk, copy.deepcopy(vv))
            else:
                set_path(tree, k, copy.deepcopy(v))
    if varied["gain"] is not None:
        set_path(tree, varied["gain_key"], varied["gain"])
    set_path(tree, "link.delay", float(varied["delay"]))
    tree["seed"] = seed
    tree["mode"] = "in-process"
    return tree


def _leaves(node: dict, prefix: str):
    for k, v in node.items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}.{k}")
        else:
            yield f"{prefix}.{k}", v


def _point(bench: Bench, varied: dict, seed: int) -> Point:
    return Point(dict(varied), seed, tree_of(bench, varied, seed))


def check(points: list) -> None:
    """Build every point's options (some parts check much at start: done only for the runs to fly); SpecError
    names the first bad cell and its option."""
    for p in points:
        try:
            build(p.tree)
        except OptionError as exc:
            where = ", ".join(f"{k} = {p.varied[k]!r}" for k in VARIED[1:] if p.varied.get(k) is not None)
            raise SpecError(f"cell ({where}, seed {p.seed}): {exc}") from None


def tuning_points(bench: Bench) -> list[Point]:
    """Each tuned method x delay x candidate gain, on the tuning scenario."""
    t = bench.tuning
    out = []
    for name, m in bench.methods.items():
        if m.tune is None:
            continue
        for delay, gain in itertools.product(bench.delays, m.tune[1]):
            varied = {"phase": "tune", "method": name, **{k: t[k] for k in SCENARIO}, "delay": delay,
                      "gain_key": m.tune[0], "gain": gain}
            out.append(_point(bench, varied, t["seed"]))
    return out


def worst(row: dict) -> float:
    """The larger of the x and y max error (cm): what the tuning and the ranks compare."""
    return max(row["error_x_max"], row["error_y_max"])


def gains(bench: Bench, rows: dict) -> dict:
    """(method, delay) -> the tuned gain: the candidate whose tuning run had the smallest worst() (the first in
    the spec's order on a tie); only where every candidate's run is done."""
    by = {}
    for p in tuning_points(bench):
        r = rows.get(p.id)
        by.setdefault((p.varied["method"], p.varied["delay"]), []).append(
            (p.varied["gain"], worst(r) if r and r.get("status") == "ok" else None, r is not None))
    out = {}
    for key, runs in by.items():
        if all(done for _, _, done in runs):
            scored = [(s if s is not None and math.isfinite(s) else math.inf, i, g) for i, (g, s, _) in
                      enumerate(runs)]
            out[key] = min(scored)[2]
    return out


def cells(bench: Bench, tuned: dict | None = None) -> list[Point]:
    """Every cell of the matrix; a tuned method's cells only at the delays whose gain is known (`tuned`)."""
    tuned = tuned or {}
    out = []
    scenario = [bench.dimension(dim) for dim, key in DIMENSIONS.items() if key in SCENARIO]
    for (name, m), *where, delay in itertools.product(bench.methods.items(), *scenario, bench.delays):
        if m.tune is not None and (name, delay) not in tuned:
            continue
        gain = tuned.get((name, delay)) if m.tune is not None else None
        varied = {"phase": "bench", "method": name, **dict(zip(SCENARIO, where)), "delay": delay,
                  "gain_key": m.tune[0] if m.tune else None, "gain": gain}
        for seed in bench.seeds:
            out.append(_point(bench, varied, seed))
    return out


def run_seconds(bench: Bench, path: str) -> float:
    """Simulated seconds of a run of `path`: its own length, or its entry's duration."""
    options = {}
    for k, v in bench.declared["paths"][path].options.items():
        set_path(options, k, v)
    return build(options).run_seconds


def n_cells(bench: Bench) -> int:
    return math.prod(len(bench.dimension(dim)) for dim in DIMENSIONS) * len(bench.delays) * len(bench.seeds)


# ----------------------------------------------------------------------------------------------- one run's command

def command(tree: dict) -> str:
    """The single-run command that flies this cell alone (in process): the same options, bit for bit."""
    args = ["python", "-m", "services.launch", tree["scenario"], "--in-process", "--seed", str(tree["seed"])]
    for name in ("controller", "duration"):
        if name in tree:
            args += [f"--{name}", _value(tree[name], bare=True)]
    rest = {k: v for k, v in tree.items() if k not in ("scenario", "seed", "mode", "controller", "duration")}
    for k, v in _leaves(rest, "") if rest else ():
        args += ["--set", f"{k[1:]}={_value(v)}"]
    return " ".join(shlex.quote(a) for a in args)


def _value(v, bare: bool = False) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if bare else '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)

