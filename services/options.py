"""Run options: one tree of settings from defaults, a TOML file (--config), and the command line.

Top-level keys are the run's own (scenario, controller, seed, ...); tables configure the cores:
[plant] (XCellParams), [disturbance], [onboard] (ControllerConfig), [rct], [link] with optional [link.up] and
[link.down], and the parts' own tables (services/parts.py: [circle], [step], [figure8], [waypoints],
[plugin.<kind>]). Any leaf can be set on the command line with `--set table.key=value` (value in TOML syntax).
Every error names the offending key; options that the run would not use (those of a part it does not fly, or
rct.kp other than onboard.kp) are errors too.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, field

from services import jit, parts, processes as process_groups
from services.ground.rct_config import RCTConfig
from services.ground.rct_da_config import RCTDAConfig
from services.link.config import LinkPair
from services.mavlink.config import MavlinkConfig
from services.onboard.controller import ControllerConfig
from services.onboard.sensors import SensorConfig
from services.plant.disturbance import DisturbanceConfig
from services.plant.params import XCellParams
from services.usage import UsageError, read_text
from services.watchdog import WatchdogConfig

MAX_DURATION_S = 36_000.0  # 10 h: 1.8 M ticks of time series
CLOCKS = ("sim", "wall")
SPAWNS = ("auto", "fork", "exec")  # how the launcher starts a service process (services/mesh/forkserver.py)
TABLES = {"plant": XCellParams, "disturbance": DisturbanceConfig, "onboard": ControllerConfig, "rct": RCTConfig,
          "rct_da": RCTDAConfig, "sensors": SensorConfig, "watchdog": WatchdogConfig,
          "mavlink": MavlinkConfig}


class OptionError(UsageError, ValueError):
    """A bad option; the message names it."""


@dataclass(frozen=True)
class RunOptions:
    scenario: str  # the path: a built-in (services.parts) or module:Class
    controller: str = "pd"  # the ground's compensator: pd (none), rct, or module:Class (flown with PD)
    onboard_controller: str = "lqr-pd"  # the onboard's controller: lqr-pd (the paper's) or module:Class
    disturbance_model: str = "vibration"  # the force: vibration, wind-field, turbulence, module:Class, or a sum a+b
    seed: int = 0  # seeds every random source: disturbance phases, link, network weights, sensors
    duration: float | None = None  # s; None = the scenario's own length
    out: str | None = None  # the run directory (--out); none = runs/<scenario>-<controller>-<time>
    mode: str = "in-process"  # "in-process" (one process, the reference) or "mesh" (set by the launcher)
    clock: str = "sim"  # "sim": lockstep, as fast as the machine allows; "wall": real time, 1x (mesh only)
    dt: float = 0.02  # control period (50 Hz)
    plant_dt: float = 0.01  # RK4 step (Gavrilets' own)
    gps_every: int = 5  # GPS fix (and the ground's sampling) every N control ticks: 10 Hz
    actuation_delay: int = 2  # ticks from the onboard's sample to the command taking effect (docs/model.md §8)
    logger: bool = True  # mesh: record every message to DIR/run.mcap
    placement: str = "auto"  # mesh, sim clock: pin the services to cores (services/mesh/placement.py), or "off"
    spawn: str = "auto"  # mesh: fork the services from a preloaded fork server, or exec each; auto: fork in sim clock
    kernels: str = "auto"  # auto: compiled (numba) in process, plain Python on the mesh; or compiled, python
    processes: object = "auto"  # mesh: which services share an OS process (services/processes.py): a preset or a table
    plant: XCellParams = field(default_factory=XCellParams)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    onboard: ControllerConfig = field(default_factory=ControllerConfig)
    rct: RCTConfig = field(default_factory=RCTConfig)
    rct_da: RCTDAConfig = field(default_factory=RCTDAConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)  # wall clock (services/watchdog.py)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)  # the MAVLink gateway (services/mavlink)
    link: LinkPair = field(default_factory=LinkPair)
    tables: dict = field(default_factory=dict)  # the parts' own option tables: dotted name -> config (build)

    def __post_init__(self):
        for kind, option in parts.KINDS.items():
            try:
                chosen = parts.resolve(kind, getattr(self, option))
            except parts.PartError as exc:
                raise OptionError(str(exc)) from None
            for part in chosen.members:
                if part.table and part.table not in TABLES and part.table not in self.tables:
                    try:  # a part's defaults when its table was not given
                        self.tables[part.table] = parts.make_config(part, {})
                    except parts.PartError as exc:
                        raise OptionError(str(exc)) from None
        if self.clock not in CLOCKS:
            raise OptionError(f"clock: unknown {self.clock!r}; choose one of {', '.join(CLOCKS)}")
        if self.mode not in ("in-process", "mesh"):
            raise OptionError(f"mode: unknown {self.mode!r}")
        if self.mode == "in-process" and self.clock == "wall":
            raise OptionError("clock: 'wall' runs the services at 1x on the mesh; the in-process loop has no clock")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise OptionError(f"seed: must be a non-negative integer, got {self.seed!r}")
        for name in ("dt", "plant_dt"):
            if not _positive(getattr(self, name)):
                raise OptionError(f"{name}: must be a positive number of seconds, got {getattr(self, name)!r}")
        if self.dt > 0.05:
            raise OptionError(f"dt: the control loop must run at 20 Hz or faster (dt <= 0.05 s), got {self.dt!r}")
        if self.duration is not None:
            if not _positive(self.duration):
                raise OptionError(f"duration: must be a positive number of seconds, got {self.duration!r}")
            if not self.dt <= self.duration <= MAX_DURATION_S:
                raise OptionError(f"duration: must be between one control period ({self.dt} s) and "
                                  f"{MAX_DURATION_S:.0f} s (every tick is kept in memory), got {self.duration!r}")
        n = round(self.dt / self.plant_dt)
        if n < 1 or abs(n * self.plant_dt - self.dt) > 1e-12 or self.plant_dt > 0.05:
            raise OptionError(f"plant_dt: {self.plant_dt} must divide dt = {self.dt} and be <= 0.05 s")
        if isinstance(self.actuation_delay, bool) or not isinstance(self.actuation_delay, int) \
                or not 0 <= self.actuation_delay <= 10:
            raise OptionError(f"actuation_delay: must be an integer number of ticks in 0..10, got "
                              f"{self.actuation_delay!r}")
        if not isinstance(self.logger, bool):
            raise OptionError(f"logger: must be true or false, got {self.logger!r}")
        if self.placement not in ("auto", "off"):
            raise OptionError(f"placement: unknown {self.placement!r}; choose auto or off")
        if self.mode == "in-process" and self.placement != "auto":
            raise OptionError("placement: only a mesh run places its services on cores")
        if self.spawn not in SPAWNS:
            raise OptionError(f"spawn: unknown {self.spawn!r}; choose one of {', '.join(SPAWNS)}")
        if self.mode == "in-process" and self.spawn != "auto":
            raise OptionError("spawn: only a mesh run starts service processes")
        try:
            composed = process_groups.check(self.processes)
        except ValueError as exc:
            raise OptionError(str(exc)) from None
        if self.mavlink.targets == "mavlink" and any("ground" in m for m in composed.values()):
            raise OptionError("processes: the ground's seat is the MAVLink relay in this run; it keeps its process")
        if self.mode == "in-process" and self.processes != process_groups.AUTO:
            raise OptionError("processes: only a mesh run starts service processes")
        if self.mode == "in-process" and not self.logger:
            raise OptionError("logger: only a mesh run has a logger; the in-process loop would ignore it")
        if self.mavlink.endpoint and self.mode != "mesh":
            raise OptionError("mavlink.endpoint: the MAVLink gateway is a mesh service (drop --in-process)")
        if self.mavlink.targets == "mavlink" and not (self.mavlink.endpoint and self.clock == "wall"):
            raise OptionError("mavlink.targets: a GCS flies the aircraft at 1x only, through --mavlink "
                              "(set --clock wall and --mavlink ENDPOINT)")
        if self.kernels not in jit.KERNELS:
            raise OptionError(f"kernels: unknown {self.kernels!r}; choose one of {', '.join(jit.KERNELS)}")
        if isinstance(self.gps_every, bool) or not isinstance(self.gps_every, int) or self.gps_every < 1:
            raise OptionError(f"gps_every: must be an integer >= 1, got {self.gps_every!r}")
        try:
            self.part("compensator").check_options(self)  # ilc: its convergence condition
        except (ValueError, parts.PartError) as exc:
            raise OptionError(str(exc)) from None

    @functools.cached_property
    def path(self):
        """The flown path (services.parts.Path), built once."""
        return self.make_part("path")

    def part(self, kind: str) -> "parts.Part":
        """The part of `kind` the options name (services/parts.py)."""
        return parts.resolve(kind, getattr(self, parts.KINDS[kind]))

    def make_part(self, kind: str):
        """The part of `kind` the options name, built from its option table (None for `pd`)."""
        return self.part(kind).build(self)

    def config_of(self, part: "parts.Part"):
        """The config a part is built with: its option table's value (None when it takes no options)."""
        if part.table is None:
            return None
        return getattr(self, part.table) if part.table in TABLES else self.tables[part.table]

    @property
    def spawn_mode(self) -> str:
        """fork or exec: auto forks in sim clock; at 1x each service keeps an interpreter of its own."""
        return self.spawn if self.spawn != "auto" else ("fork" if self.clock == "sim" else "exec")

    def process_groups(self, names) -> dict[str, tuple[str, ...]]:
        """The groups of services that share a process in a run of these services (services/processes.py)."""
        return process_groups.groups(self.processes, self.clock, names)

    @property
    def run_seconds(self) -> float:
        return self.duration if self.duration is not None else self.path.duration

    @property
    def n_ticks(self) -> int:
        return int(round(self.run_seconds / self.dt))

    @property
    def n_samples(self) -> int:
        """GPS fixes (and ground samples) in the run: ticks 0, gps_every, 2 gps_every, ..."""
        return (self.n_ticks - 1) // self.gps_every + 1

    def to_tree(self) -> dict:
        """Plain nested dict of every option (for summary.json and MCAP metadata)."""
        tree = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "tables":
                for name, config in value.items():
                    set_path(tree, name, parts.config_dict(config))
            elif isinstance(value, LinkPair):
                tree[f.name] = value.to_dict()
            elif dataclasses.is_dataclass(value):
                tree[f.name] = dataclasses.asdict(value)
            else:
                tree[f.name] = value
        return tree


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def load_toml(path: str, option: str = "config file") -> dict:
    try:
        return tomllib.loads(read_text(path, option))
    except UsageError as exc:
        raise OptionError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise OptionError(f"{option} {path!r} is not valid TOML: {exc}") from None


def merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def set_path(tree: dict, dotted: str, value) -> None:
    *parents, leaf = dotted.split(".")
    node = tree
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise OptionError(f"--set {dotted}: {p} is not a table")
    node[leaf] = value


def parse_value(text: str):
    """A --set value in TOML syntax (1.5, true, "pd", [1, 2]); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def build(tree: dict) -> RunOptions:
    """RunOptions from a nested dict; unknown keys and bad values raise OptionError naming them."""
    top = {f.name for f in dataclasses.fields(RunOptions)} - {"tables"}
    own = {name.split(".")[0] for kind in parts.KINDS for name in parts.tables(kind)} | {"plugin"}
    unknown = sorted(set(tree) - top - own)
    if unknown:
        raise OptionError(f"unknown option(s): {', '.join(unknown)}")
    if "scenario" not in tree:
        raise OptionError(f"scenario: missing ({', '.join(parts.builtins('path'))} or module:Class)")
    kwargs = {"tables": _part_tables(tree)}
    for name, value in tree.items():
        if name in own and name not in top:
            continue
        if name in TABLES:
            kwargs[name] = _table(name, TABLES[name], value)
        elif name == "link":
            if not isinstance(value, dict):
                raise OptionError("link: must be a table")
            try:
                kwargs[name] = LinkPair.from_dict(value)
            except (ValueError, TypeError) as exc:
                raise OptionError(f"link: {exc}") from None
        else:
            kwargs[name] = value
    _check_kp(tree, kwargs)
    try:
        return RunOptions(**kwargs)
    except OptionError:
        raise
    except (ValueError, TypeError) as exc:
        raise OptionError(str(exc)) from None


def _table(name: str, cls, value) -> object:
    if not isinstance(value, dict):
        raise OptionError(f"{name}: must be a table")
    try:
        return parts.fill(cls, value, name)
    except parts.PartError as exc:
        raise OptionError(str(exc)) from None


def _get(tree: dict, dotted: str):
    node = tree
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


def _part_tables(tree: dict) -> dict:
    """Configs of the flown parts' own tables; options of a part that is not flown are an error (ignored)."""
    out = {}
    for kind, option in parts.KINDS.items():
        try:
            chosen = parts.resolve(kind, tree.get(option, _default(option)))
        except parts.PartError as exc:
            raise OptionError(str(exc)) from None
        candidates = dict(parts.tables(kind))
        candidates[f"plugin.{kind}"] = None
        used = {p.table: p for p in chosen.members if p.table}
        for table, part in candidates.items():
            values = _get(tree, table)
            if table in used:
                if table not in TABLES:
                    try:
                        out[table] = parts.make_config(used[table], values)
                    except parts.PartError as exc:
                        raise OptionError(str(exc)) from None
                continue
            if values is None or table in chosen.also:  # rct-da also reads [rct] (its network)
                continue
            if not isinstance(values, dict):
                raise OptionError(f"{table}: must be a table")
            # rct.kp follows onboard.kp (_check_kp); the onboard core reads these [onboard] keys whatever flies
            ignore = {"rct": ("kp",), "onboard": ("kp", "link_timeout", "fallback_tau", "path")}.get(table, ())
            unused = [k for k in (parts.differs_from_default(part, values) if part else sorted(values))
                      if k not in ignore]
            if unused:
                raise OptionError(f"{table}.{unused[0]}: set, but {option} = {chosen.name!r} does not use "
                                  f"[{table}] (an option that would be ignored)")
    return out


def _default(option: str):
    return next(f.default for f in dataclasses.fields(RunOptions) if f.name == option)


def _check_kp(tree: dict, kwargs: dict) -> None:
    """The RCT's training signal v = kp e + kd ė uses the onboard's position gain: rct.kp follows onboard.kp, and a
    different rct.kp is an error (it used to be replaced silently)."""
    kp = kwargs.get("onboard", ControllerConfig()).kp
    given = _get(tree, "rct.kp")
    if given is not None and given != kp:
        raise OptionError(f"rct.kp: {given!r} differs from onboard.kp = {kp!r}; the RCT's training signal uses the "
                          "onboard's position gain, so set onboard.kp instead")
    kwargs["rct"] = dataclasses.replace(kwargs.get("rct", RCTConfig()), kp=kp)
