"""The plug-in seam: the parts a user may replace, their Protocols, and the registry that names them.

Four kinds of part, each chosen by one top-level option:

| kind          | option               | built-ins                                   | option table of a built-in  |
|---------------|----------------------|---------------------------------------------|-----------------------------|
| `compensator` | `controller`         | `pd` (none), `rct`, `pi`; `rct-da`,         | `[rct]`, `[pi]`, `[rct_da]`,|
|               |                      | `pi-smith` (Grounds)                        | `[pi_smith]`                |
| `path`        | `scenario`           | `step`, `circle`, `figure8`, `waypoints`    | `[step]`, `[circle]`, ...   |
| `onboard`     | `onboard_controller` | `lqr-pd`, `lqi`, `dob`                      | `[onboard]`, `[lqi]`, `[dob]` |
| `disturbance` | `disturbance_model`  | `vibration`, `wind-field`, `turbulence`     | `[disturbance]`, ...        |

A disturbance may also be a sum, `disturbance_model = "wind-field+turbulence"`: each term reads its own table.

A part is named by a built-in name or by a dotted path `module:Class` importable on the Python path (on every dask
worker too). A plug-in's options come from `[plugin.<kind>]` (e.g. `[plugin.compensator]`, or
`--set plugin.compensator.gain=2`); they fill the class's `Config` dataclass if it has one (unknown keys and its
own `__post_init__` errors fail at start, naming the key), and a class without `Config` takes no options. Every
part is constructed as `Class(config, ctx)`: `config` is that Config instance (None without one), `ctx` the
run's `Context`. Options of a part that is not flown are an error (they would be ignored).

Registering a built-in is one line at the end of this file (strings are imported only when the part is flown, so
torch stays unloaded while options are read); its options are then the table named after it (or `table=`):

    register("compensator", "rct", "services.ground.rct:RCT", config="services.ground.rct_config:RCTConfig",
             rct_form=True)

A compensator written in RCT's own form, `Class(config, seed)` with `step(xd, vd, ad, e, edot)`, adds
`rct_form=True` (services/ground/compensators.py adapts it). The `controller` option may also name a whole ground
station of its own (`ground=True`, the Ground Protocol: rct-da, with its delay estimator and preview); its factory
is called as `factory(config, opts)` with the run's options, since a ground needs more than the Context.

The factories of the cores live beside their classes (make_plant in services/plant/core.py, make_onboard,
make_ground, make_link, make_receiver, make_clock) and take the run's options; services/compose.py only wires.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
from dataclasses import dataclass
from typing import Any, Optional, Protocol, runtime_checkable

import numpy as np

from services.ground.core import XY, Fix, PathPoint  # noqa: F401 (what a Compensator is given)
from services.seeding import rng
from services.state import State

NED = tuple[float, float, float]  # (north, east, down)


class PartError(ValueError):
    """A part that cannot be named, imported or configured; the message names the option."""


# ----------------------------------------------------------------------------------------------- the Protocols

@dataclass(frozen=True)
class Context:
    """What every part is built with, from the run's options."""

    seed: int  # the run's seed; draw randomness only from ctx.rng(name)
    dt: float  # s, control period (onboard tick)
    plant_dt: float  # s, plant integration step (the disturbance is sampled once per step)
    sample_dt: float  # s, the ground's sampling period (= dt * gps_every): how often a compensator is offered a fix
    kp: float  # 1/s, the onboard's position-loop gain (onboard.kp): u = kp (e + C_N) + kd (ė + Ċ_N), kd = 1
    actuation_delay: int  # control ticks from the onboard's sample to its command taking effect
    plant: Any  # services.plant.params.XCellParams of the flown helicopter
    onboard: Any = None  # the [onboard] table (ControllerConfig): what the onboard baselines build on

    def rng(self, name: str) -> np.random.Generator:
        """A numpy Generator of its own for the stream `name`, from the run's seed (services/seeding.py)."""
        return rng(self.seed, name)


def context_of(opts) -> Context:
    """The Context of a run (services.options.RunOptions)."""
    return Context(seed=opts.seed, dt=opts.dt, plant_dt=opts.plant_dt, sample_dt=opts.dt * opts.gps_every,
                   kp=opts.onboard.kp, actuation_delay=opts.actuation_delay, plant=opts.plant,
                   onboard=opts.onboard)


@runtime_checkable
class Compensator(Protocol):
    """The ground's compensator (RCT's slot): what is added to the reference the onboard flies (eq. 16).

    `step` is called at a ground sample (every ctx.sample_dt s, the GPS rate) when a fresh fix has arrived that
    the onboard flew with this ground's compensation (comp = 1); otherwise the ground holds the last output.
    It returns (C_N, Ċ_N): the position offset in m and its rate in m/s, each an (x, y) pair, for the path sample
    at `now`; the onboard flies x_d + C_N at velocity v_d + Ċ_N and advances C_N along Ċ_N between messages.
    Returning zeros flies plain PD, exactly. Optional: `report() -> dict` (JSON-able), stored in the summary;
    `fade(elapsed_s, now) -> (C_N, Ċ_N) | None`, called instead of holding while the ground is blind (the up link
    silent, or the onboard in its failsafe): nobody has checked the compensation for `elapsed_s` more seconds, so
    fade it towards zero (RCT: its output layer leaks with rct.forget_tau) and return it at `now`.
    """

    def step(self, now: PathPoint, fix: Fix) -> tuple[XY, XY]: ...


@runtime_checkable
class Path(Protocol):
    """The desired path (the scenario). `duration` (s) is the default run length."""

    duration: float

    def sample(self, t: float) -> tuple[NED, NED, NED]:
        """Desired position (m), velocity (m/s), acceleration (m/s²), world frame north-east-down, at t (s)."""
        ...


@runtime_checkable
class OnboardController(Protocol):
    """The onboard's control law. `dt` is its period (s, = ctx.dt). Commands computed at tick k take effect at
    tick k + ctx.actuation_delay."""

    dt: float

    def command(self, s: State, ref) -> tuple[float, float, float, float]:
        """Controls (lat, lon, col, ped) in rad for the plant state s (services.state.State: x, y, z [m, NED],
        u, v, w [m/s, body], phi, theta, psi [rad], p, q, r [rad/s]; a plain 12-tuple in that order is allowed)
        and `ref`, a services.onboard.controller.Reference: x_d, y_d, z_d (m), vx_d, vy_d (m/s), cn_x, cn_y (m),
        cn_dot_x, cn_dot_y (m/s). Saturate to the actuator limits."""
        ...


@runtime_checkable
class Disturbance(Protocol):
    """A force on the helicopter, as a world-frame acceleration. A plug-in written as `sample(t)` still works: it
    is adapted once, when the part is built (`with_state`)."""

    def sample(self, t: float, state: State) -> NED:
        """Acceleration (north, east, down) in m/s² at t (s) for the helicopter's state at that time (the start of
        the plant step); called once per plant step, in time order."""
        ...


class _TimeOnly:
    """A disturbance written as `sample(t)`, given the state it does not use."""

    def __init__(self, part):
        self.part = part

    def sample(self, t, state):
        return self.part.sample(t)


class Sum:
    """Disturbances added, in the order named."""

    def __init__(self, terms):
        self.terms = terms

    def sample(self, t, state):
        x = y = z = 0.0
        for term in self.terms:
            dx, dy, dz = term.sample(t, state)
            x, y, z = x + dx, y + dy, z + dz
        return (x, y, z)


def with_state(part):
    """`part` if its `sample` takes (t, state), else it wrapped so that it does."""
    try:
        inspect.signature(part.sample).bind(0.0, None)
    except TypeError:
        return _TimeOnly(part)
    except ValueError:  # no signature to read (a builtin): take it as written for (t, state)
        pass
    return part


@runtime_checkable
class Ground(Protocol):
    """A whole ground station: services.ground.core.GroundCore flies a Compensator; rct-da is one of its own
    (services/ground/rct_da.py). Every ground sample (ctx.sample_dt s) `tick(k)` returns the Ref message for
    control tick k (path sample at t_k = k dt in m, m/s, plus C_N in m and Ċ_N in m/s); `on_gps(msg, t_rx_ns)`
    hands it a Gps fix delivered at t_rx_ns (run time, ns); `start_at(k, every)` restarts it at tick k (a respawned
    ground); `take_faults()` returns and clears its Fault messages. `estimate`: a DelayEstimate due this sample
    (published on graph.DELAY when `delay_estimates`), else None. `report()`: what it adds to the summary."""

    rct: Any  # its compensator (its `report()` goes in the summary), None for plain PD
    fixes_used: int  # fixes it learnt from
    rejected: dict  # reason -> fixes refused
    delay_estimates: bool
    estimate: Any

    def on_gps(self, msg, t_rx_ns: int | None = None) -> None: ...

    def tick(self, k: int): ...

    def start_at(self, k: int, every: int) -> None: ...

    def take_faults(self) -> list: ...

    def report(self) -> dict: ...


# ----------------------------------------------------------------------------------------------- the registry

KINDS = {"compensator": "controller", "path": "scenario", "onboard": "onboard_controller",
         "disturbance": "disturbance_model"}  # kind -> the option that names it
PROTOCOLS = {"compensator": Compensator, "path": Path, "onboard": OnboardController, "disturbance": Disturbance}


@dataclass(frozen=True)
class Part:
    kind: str
    name: str
    factory: Any  # "module:attr", a callable (config, ctx) -> part, or None (no part: `pd`)
    config: Any = None  # "module:attr" or a dataclass type, or None (takes no options)
    table: Optional[str] = None  # dotted name of its option table
    rct_form: bool = False  # a compensator in RCT's own form (services/ground/compensators.py)
    also: tuple = ()  # other tables the part reads (rct-da: [rct], its network)
    ground: bool = False  # a whole Ground, built as factory(config, opts) (rct-da)
    terms: tuple = ()  # a sum of disturbances ("wind-field+turbulence"): its parts, each with its own table

    @property
    def members(self) -> tuple:
        """The parts whose tables the run reads: the terms of a sum, else the part itself."""
        return self.terms or (self,)

    @property
    def config_class(self):
        return _load(self.config) if isinstance(self.config, str) else self.config

    @property
    def plugin(self) -> bool:
        return any(":" in p.name for p in self.members)

    def make(self, config, ctx):
        """The part from its config and the run's Context (a Ground: the run's options)."""
        if self.factory is None:
            return None
        if self.rct_form:
            from services.ground.compensators import error_driven

            return error_driven(self.factory)(config, ctx)
        f = _load(self.factory) if isinstance(self.factory, str) else self.factory
        part = f(config, ctx)
        return with_state(part) if self.kind == "disturbance" else part

    def build(self, opts):
        """The part for the run `opts` (services.options.RunOptions), from its option table."""
        if self.terms:
            return Sum([p.build(opts) for p in self.terms])
        return self.make(opts.config_of(self), opts if self.ground else context_of(opts))


REGISTRY: dict[str, dict[str, Part]] = {kind: {} for kind in KINDS}


def register(kind: str, name: str, factory, config=None, table: str | None = None, rct_form: bool = False,
             also: tuple = (), ground: bool = False) -> None:
    """Name a built-in part. `factory(config, ctx)` builds it (a class is a factory); `table` defaults to `name`
    when the part has a config. `rct_form`: a compensator written like RCT, `Class(config, seed)` with
    `step(xd, vd, ad, e, edot)` (factory is then "module:Class"), adapted to the Compensator Protocol.
    `ground`: the `controller` names a whole Ground, `factory(config, opts)`."""
    if kind not in REGISTRY:
        raise ValueError(f"unknown part kind {kind!r}; one of {', '.join(KINDS)}")
    if ":" in name or "." in name:
        raise ValueError(f"built-in part name {name!r} must not contain ':' or '.'")
    if rct_form and (kind != "compensator" or not isinstance(factory, str)):
        raise ValueError("rct_form is for a compensator named as \"module:Class\"")
    if ground and kind != "compensator":
        raise ValueError("ground is for a part the controller option names")
    REGISTRY[kind][name] = Part(kind, name, factory, config, table or (name if config is not None else None),
                                rct_form, tuple(also), ground)


def builtins(kind: str) -> list[str]:
    return list(REGISTRY[kind])


def resolve(kind: str, name) -> Part:
    """The part `name` of `kind`: a built-in, or `module:Class` imported now. PartError names the option."""
    option = KINDS[kind]
    if not isinstance(name, str):
        raise PartError(f"{option}: must be a name, got {name!r}")
    if name in REGISTRY[kind]:
        return REGISTRY[kind][name]
    if kind == "disturbance" and "+" in name:
        return _sum(name)
    if ":" not in name:
        raise PartError(f"{option}: unknown {name!r}; choose one of {', '.join(REGISTRY[kind])} "
                        "or a plug-in module:Class")
    try:
        cls = _load(name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise PartError(f"{option}: cannot load plug-in {name!r}: {exc}") from None
    if not callable(cls):
        raise PartError(f"{option}: plug-in {name!r} is not a class")
    needed = [m for m in _methods(kind) if not callable(getattr(cls, m, None))]
    if needed:
        raise PartError(f"{option}: plug-in {name!r} has no {', '.join(needed)} method "
                        f"(see services.parts.{PROTOCOLS[kind].__name__})")
    config = getattr(cls, "Config", None)
    if config is not None and not dataclasses.is_dataclass(config):
        raise PartError(f"{option}: plug-in {name!r}: its Config must be a dataclass")
    return Part(kind, name, cls, config, f"plugin.{kind}")


def _sum(name: str) -> Part:
    """The disturbance `a+b+...`: each term a built-in or one plug-in, each read from its own table."""
    names = [n.strip() for n in name.split("+")]
    if not all(names) or len(set(names)) != len(names):
        raise PartError(f"disturbance_model: {name!r}: name each disturbance once, joined by '+'")
    terms = tuple(resolve("disturbance", n) for n in names)
    if sum(p.plugin for p in terms) > 1:
        raise PartError(f"disturbance_model: {name!r}: at most one plug-in (they would share [plugin.disturbance])")
    return Part("disturbance", name, None, terms=terms)


def make_config(part: Part, values: dict | None):
    """The part's config from its option table (None when it takes none). PartError names the key."""
    values = {} if values is None else values
    table = part.table or f"plugin.{part.kind}"
    if not isinstance(values, dict):
        raise PartError(f"{table}: must be a table")
    cls = part.config_class
    if cls is None:
        if values:
            raise PartError(f"{table}: {part.name} takes no options, got {', '.join(sorted(values))}")
        return None
    return fill(cls, values, table)


def fill(cls, values: dict, table: str):
    """`cls(**values)` for the option table `table`; PartError names the table and the key."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise PartError(f"{table}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise PartError(f"{table}: {exc}") from None


def config_dict(config) -> dict:
    return {} if config is None else dataclasses.asdict(config)


def differs_from_default(part: Part, values: dict) -> list[str]:
    """The keys of `values` that differ from the part's defaults (what would be ignored if it is not flown)."""
    cls = part.config_class
    if cls is None:
        return sorted(values)
    defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return sorted(k for k, v in values.items() if k not in defaults or _norm(v) != _norm(defaults[k]))


def tables(kind: str) -> dict[str, Part]:
    """Option table -> built-in part, for one kind."""
    return {p.table: p for p in REGISTRY[kind].values() if p.table}


def report(part) -> dict:
    """A compensator's own report for the summary (its `report()`, else nothing)."""
    f = getattr(part, "report", None)
    return dict(f()) if callable(f) else {}


def _norm(v):
    return [_norm(x) for x in v] if isinstance(v, (list, tuple)) else v


def _methods(kind: str) -> list[str]:
    return {"compensator": ["step"], "path": ["sample"], "onboard": ["command"], "disturbance": ["sample"]}[kind]


def _load(dotted: str):
    module, _, attr = dotted.partition(":")
    if not module or not attr:
        raise ValueError(f"{dotted!r} is not module:Class")
    obj = importlib.import_module(module)
    for a in attr.split("."):
        obj = getattr(obj, a)
    return obj


def _path(config, ctx):
    return config  # the built-in paths are their own (frozen dataclass) configs


# ----------------------------------------------------------------------------------------------- built-ins

register("compensator", "pd", None)
register("compensator", "rct", "services.ground.rct:RCT", config="services.ground.rct_config:RCTConfig", rct_form=True)
register("compensator", "rct-da", "services.ground.rct_da:rct_da_ground",
         config="services.ground.rct_da_config:RCTDAConfig", table="rct_da", also=("rct",), ground=True)
register("path", "step", _path, config="services.ground.trajectory:Step")
register("path", "circle", _path, config="services.ground.trajectory:Circle")
register("path", "figure8", _path, config="services.ground.trajectory:FigureEight")
register("path", "waypoints", _path, config="services.ground.trajectory:Waypoints")
register("onboard", "lqr-pd", "services.onboard.controller:lqr_pd",
         config="services.onboard.controller:ControllerConfig", table="onboard")
register("onboard", "lqi", "services.onboard.lqi:lqi", config="services.onboard.lqi:LQIConfig", also=("onboard",))
register("onboard", "dob", "services.onboard.dob:dob", config="services.onboard.dob:DOBConfig", also=("onboard",))
register("disturbance", "vibration", "services.plant.disturbance:vibration",
         config="services.plant.disturbance:DisturbanceConfig", table="disturbance")
register("disturbance", "turbulence", "services.plant.turbulence:turbulence",
         config="services.plant.turbulence:TurbulenceConfig")
register("disturbance", "wind-field", "services.plant.wind:wind_field", config="services.plant.wind:WindFieldConfig",
         table="wind_field")
register("compensator", "pi", "services.ground.pi:PI", config="services.ground.pi:PIConfig")
register("compensator", "pi-smith", "services.ground.pi_smith:pi_smith_ground", config="services.ground.pi:PIConfig",
         table="pi_smith", ground=True)
