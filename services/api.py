"""The Python API: fly a run from keyword options, simulate one with parts given as objects, load a recorded one.

    import services
    f = services.fly("circle", controller="rct", delay=1.0, duration=60)
    f.error_cm["x"]["max"], f.series["x"], f.plot().savefig("circle.png")

The keywords are the launcher's flags by their Python names (services/launch.py) and any option of the tree by its
top-level name, a table as a dict; they go through the launcher's parsing and the same checks, so a bad one fails
at once naming the field (docs/api.md). Only the standard library is imported at the top: every service process
imports the `services` package, and torch, zenoh, pandas and matplotlib load when a function needs them.
"""
from __future__ import annotations

import json
import os
import tempfile

FLAGS = ("controller", "seed", "duration", "clock", "config", "link_config", "no_logger", "no_disturbance")
SWITCHES = ("no_logger", "no_disturbance")  # the launcher's store_true flags
SUMMARY, SERIES = "summary.json", "timeseries.npz"
# What simulate's part arguments name: keyword -> (part kind, the option naming the part).
PART_ARGS = {"path": ("path", "scenario"), "compensator": ("compensator", "controller"),
             "disturbance": ("disturbance", "disturbance_model"), "onboard": ("onboard", "onboard_controller")}


class Flight:
    """One run's result: `summary` (summary.json's dict), `arrays` (timeseries.npz's numpy arrays), `series` (the
    same as a pandas DataFrame, units in docs/api.md), `error_cm`, `plot()`; `run_dir` where it was written."""

    def __init__(self, summary: dict, arrays: dict, run_dir: str | None = None):
        self.summary, self.arrays, self.run_dir = summary, arrays, run_dir
        self._series = None

    @property
    def series(self):
        """One row per control tick, one named column per quantity (docs/api.md)."""
        if self._series is None:
            import pandas

            self._series = pandas.DataFrame(dict(self.arrays))
        return self._series

    @property
    def error_cm(self) -> dict:
        """{"x": {"rms", "max"}, "y": {...}}: desired minus true position over every tick, cm (as summary.json)."""
        return self.summary["error_cm"]

    def __repr__(self) -> str:
        e = self.error_cm
        return (f"<Flight {self.summary.get('scenario')} / {self.summary.get('controller')} / "
                f"{self.summary.get('mode')}: x rms {e['x']['rms']:.2f} max {e['x']['max']:.2f} cm, "
                f"y rms {e['y']['rms']:.2f} max {e['y']['max']:.2f} cm>")

    def save(self, out: str) -> str:
        """Write summary.json and timeseries.npz into `out` (what load reads back); returns `out`."""
        from services.outputs import write_run

        problems = write_run(out, self.summary, self.arrays)
        if problems:
            raise OSError(f"{out}: {'; '.join(problems)}")
        return out

    def plot(self, *others: "Flight", labels=None):
        """A matplotlib Figure: the path seen from above and the error per axis over time, for this flight and
        `others` (labels: one per flight, default the controllers). Built without pyplot, so it needs no
        display: `fig.savefig("flight.png")`."""
        from matplotlib.figure import Figure

        flights = (self, *others)
        labels = list(labels) if labels is not None else [f.summary.get("controller", "?") for f in flights]
        if len(labels) != len(flights):
            raise ValueError(f"labels: {len(labels)} given for {len(flights)} flights")
        fig = Figure(figsize=(12, 5), layout="constrained")
        grid = fig.add_gridspec(2, 2, width_ratios=(1, 1.6))
        top, ex = fig.add_subplot(grid[:, 0]), fig.add_subplot(grid[0, 1])
        ey = fig.add_subplot(grid[1, 1], sharex=ex)
        a = self.arrays
        top.plot(a["y_d"], a["x_d"], "k--", lw=1, label="desired")
        for f, label in zip(flights, labels):
            s = f.arrays
            top.plot(s["y"], s["x"], lw=1, label=label)
            ex.plot(s["t"], 100 * (s["x_d"] - s["x"]), lw=1, label=label)
            ey.plot(s["t"], 100 * (s["y_d"] - s["y"]), lw=1, label=label)
        top.set(xlabel="east y [m]", ylabel="north x [m]", title="path, top view")
        top.set_aspect("equal", adjustable="datalim")
        top.legend(fontsize="small")
        ex.set(ylabel="error x [cm]", title="tracking error (desired − true)")
        ey.set(xlabel="t [s]", ylabel="error y [cm]")
        for ax in (ex, ey):
            ax.grid(alpha=0.3)
        return fig


def build_options(scenario, mesh: bool = False, out: str | None = None, set: dict | None = None, **keywords):
    """The RunOptions that `fly` flies: the launcher's tree from the flags among `keywords`, then the other
    keywords as options of the tree (tables as dicts, merged), then `set` ({dotted name: value}, like --set).
    OptionError names a bad field."""
    from services import launch
    from services.options import OptionError, build, merge, set_path

    if not isinstance(mesh, bool):
        raise OptionError(f"mesh: must be True or False, got {mesh!r}")
    if "mode" in keywords:
        raise OptionError("mode: give mesh=True to fly on the mesh (the default is in process)")
    args = launch.parser().parse_args(["scenario"])  # every flag at its default
    args.scenario, args.in_process, args.out = scenario, not mesh, out
    for name in FLAGS + tuple(launch.LINK_FLAGS):
        if name in keywords:
            value = keywords.pop(name)
            if name in SWITCHES and not isinstance(value, bool):
                raise OptionError(f"{name}: must be True or False, got {value!r}")
            setattr(args, name, value)
    tree = launch.tree_from_args(args)
    for name, value in keywords.items():
        tree[name] = merge(tree[name], value) if isinstance(value, dict) and isinstance(tree.get(name), dict) \
            else value
    if set is not None:
        if not isinstance(set, dict):
            raise OptionError(f"set: must be a dict of dotted name -> value, got {set!r}")
        for dotted, value in set.items():
            set_path(tree, dotted, value)
    return build(tree)


def fly(scenario: str, *, mesh: bool = False, out: str | None = None, quiet: bool = True, **keywords) -> Flight:
    """Fly `scenario` with the launcher's options given as keywords (see `build_options`): in process, or on the mesh
    (mesh=True: every service its own process, into `out` or a new temporary directory, kept as `run_dir`).
    In process, `out` is written only when given."""
    return _fly(build_options(scenario, mesh=mesh, out=out, **keywords), out, quiet)


def simulate(path, compensator=None, *, disturbance=None, onboard=None, mesh: bool = False, out: str | None = None,
             quiet: bool = True, **keywords) -> Flight:
    """Fly with parts given as objects: `path` (services.parts.Path), `compensator` (Compensator), `disturbance`
    (Disturbance), `onboard` (OnboardController), each an object meeting its Protocol or a name as in `fly`; a
    dict for `disturbance` or `onboard` is the built-in's option table. An object is flown as it is, in process
    only (the mesh's services build their parts by name): pass a fresh one per flight."""
    from services import parts
    from services.options import OptionError

    if path is None:
        raise OptionError("path: missing (a name as in fly, or an object with duration and sample)")
    given = {"path": path, "compensator": compensator, "disturbance": disturbance, "onboard": onboard}
    added = []
    try:
        for arg, value in given.items():
            kind, option = PART_ARGS[arg]
            if value is not None and option in keywords:
                raise OptionError(f"{arg}: given twice, also as {option}={keywords[option]!r}")
            if value is None or isinstance(value, str):
                if value is not None:
                    keywords[option] = value
                continue
            if isinstance(value, dict) and arg in ("disturbance", "onboard"):
                keywords[arg] = value
                continue
            if mesh:
                raise OptionError(f"{arg}: an object flies in process only; name it as module:Class for the mesh")
            keywords[option] = _adopt(kind, arg, value)
            added.append((kind, keywords[option]))
        scenario = keywords.pop("scenario")
        return _fly(build_options(scenario, mesh=mesh, out=out, **keywords), out, quiet)
    finally:
        for kind, name in added:
            parts.REGISTRY[kind].pop(name, None)


def _adopt(kind: str, arg: str, obj) -> str:
    """Register `obj` as a part of `kind` for one flight; returns the name it is flown under."""
    from services import parts
    from services.options import OptionError

    protocol = parts.PROTOCOLS[kind]
    members = [m for m in (*vars(protocol), *getattr(protocol, "__annotations__", {})) if not m.startswith("_")]
    missing = [m for m in dict.fromkeys(members) if not hasattr(obj, m)]
    if missing:
        raise OptionError(f"{arg}: {obj!r} has no {', '.join(missing)} (see services.parts.{protocol.__name__})")
    name = f"<{type(obj).__name__}>"
    if name in parts.REGISTRY[kind]:
        raise OptionError(f"{arg}: a part named {name} is already flying")
    parts.register(kind, name, lambda config, ctx: obj)
    return name


def _fly(opts, out: str | None, quiet: bool) -> Flight:
    from services.outputs import write_run

    if opts.mode == "in-process":
        from services.inprocess import run

        summary, arrays = run(opts)
    else:
        from services.mesh_run import MeshError, run_mesh

        out = out or tempfile.mkdtemp(prefix=f"rotorlink-{opts.scenario}-")
        try:
            summary, arrays = run_mesh(opts, out, quiet=quiet)
        except MeshError as exc:
            write_run(out, exc.summary)
            raise
    if out is not None:
        write_run(out, summary, arrays)
    return Flight(summary, arrays, out)


def load(path: str) -> Flight:
    """The Flight of a recorded run: a run directory (its summary.json and timeseries.npz, else its run.mcap) or
    an MCAP log, whose time series comes from the services' reports in it and whose summary is rebuilt."""
    p = os.fspath(path)
    if os.path.isdir(p):
        if os.path.isfile(os.path.join(p, SUMMARY)) and os.path.isfile(os.path.join(p, SERIES)):
            import numpy as np

            with open(os.path.join(p, SUMMARY)) as f:
                summary = json.load(f)
            with np.load(os.path.join(p, SERIES)) as npz:
                arrays = {name: npz[name] for name in npz.files}
            return Flight(summary, arrays, p)
        from services.analysis.load import resolve

        p = resolve(p)
    return _from_log(p)


def _from_log(path: str) -> Flight:
    from services import graph, messages
    from services.analysis.load import run_options
    from services.inprocess import fault_list, make_summary
    from services.logger.reader import load_series
    from services.mesh_run import series_from_log

    meta, opts = run_options(path)
    arrays = series_from_log(opts, path)
    summary = make_summary(opts, arrays, 0.0, opts.mode)
    summary["wall_s"] = None  # not in the log
    run_id = meta.get("run", "")
    keys = [messages.key(run_id, k) for k in graph.FAULTS]
    summary["faults"] = fault_list([m for ms in load_series(path, keys).values() for m in ms])
    summary["run_id"] = run_id
    return Flight(summary, arrays, os.path.dirname(os.path.abspath(path)))
