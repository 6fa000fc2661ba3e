"""The run's graph, declared once: every key, its message kind, the service that owns it and who reads it.

Key names (`rotorlink/<run>/<suffix>`), the message kind of each key, the launch order, the logger's drain counts
and the access rules (services/mesh/security.py) all derive from this table; no other module spells a key.

A key's owner is the only identity that may put on it. The link runs at its receiving end (docs/conventions.md),
so the delivered side of each direction (`ground/gps`, `air/ref`) is put by the receiving service itself.
"""
from __future__ import annotations

from dataclasses import dataclass

# Keys (suffixes after rotorlink/<run>/).
POSE = "heli/pose"  # the true state: position NED, body velocity, Euler angles, rates
CMD = "heli/cmd"  # lat, lon, col, ped (rad)
GPS_SENT = "air/gps"  # onboard -> up link: position and velocity, world frame
GPS = "ground/gps"  # up link (at the ground) -> ground: the same bytes, at the delivery time
REF_SENT = "ground/ref"  # ground -> down link: path sample + C_N + its rate, as in the paper
REF = "air/ref"  # down link (at the onboard) -> onboard: the same bytes, at the delivery time
GPS_LOST = "ground/gps/lost"  # the up link dropped that fix
REF_LOST = "air/ref/lost"  # the down link dropped that path message
UP_STATS = "link/up/stats"  # sent, delivered, dropped, duplicated, reordered, delay histogram
DOWN_STATS = "link/down/stats"  # the same for the down link
DELAY = "ground/delay"  # rct-da: the ground's estimate of the link's delays and the clocks' offset
FAULTS_AIR = "air/fault"  # the onboard's failsafe state changes (and its watchdog)
FAULTS_PLANT = "heli/fault"  # the plant's watchdog: its deadlines, the flight envelope (services/watchdog.py)
FAULTS_GROUND = "ground/fault"  # the ground's view of the up link
FAULTS_RUN = "launcher/fault"  # services lost and respawned, as the launcher saw them
FAULTS = (FAULTS_AIR, FAULTS_PLANT, FAULTS_GROUND, FAULTS_RUN)  # every fault key, for those that read them all
REPORT_PLANT = "report/plant"  # the plant's per-tick rows, at the end (report/<service>)
REPORT_ONBOARD = "report/onboard"  # the compensation the onboard applied per tick, at the end
MAV_TARGET = "mavlink/target"  # a MAVLink GCS's position target as a path message (mavlink.targets = "mavlink")
CTL = "ctl"  # ctl/<service>: each service's Status
# The per-tick and per-sample data keys. In sim clock the logger does not subscribe to them: a second, cross-core
# subscriber doubles the cost of every put on the lockstep's critical path (docs/performance.md). Their owners
# send the logger each message as it was put (payload and attachment), in order, in Tap batches on
# tap/<owner>; the logger records them under their own keys. A link's deliveries and losses share one owner, so
# their order (which the live view's link panel depends on) is kept.
TAPPED = frozenset({POSE, CMD, GPS_SENT, GPS, REF_SENT, REF, GPS_LOST, REF_LOST})

# Keys whose seq counts every put of their owner from 0 to the end of the flight (the aircraft never restarts): a
# gap in what a reader got is a loss on its link (services/logger/losses.py).
SEQUENCED = frozenset({POSE, CMD, GPS_SENT})

AIRCRAFT = ("plant", "onboard")  # losing one of these ends the flight
SERVICES = ("logger", "ground", "onboard", "plant")  # launch order: the recorder first, the pace-maker last
OBSERVERS = ("logger", "viewer", "mavlink")  # may subscribe to every key of the run, put their own ctl/<name>
MAVLINK = "mavlink"  # the MAVLink gateway (services/mavlink): an observer that also owns what a GCS may send


def tap(service: str) -> str:
    """tap/<service>: the logger's batched copy of what `service` put on its TAPPED keys (sim clock)."""
    return f"tap/{service}"


@dataclass(frozen=True)
class Topic:
    suffix: str
    kind: str  # services.messages.KINDS
    owner: str  # the one service that puts on it
    readers: tuple[str, ...]  # services that subscribe to it (the logger reads everything)


TOPICS: dict[str, Topic] = {t.suffix: t for t in (
    Topic(POSE, "pose", "plant", ("onboard",)),
    Topic(CMD, "cmd", "onboard", ("plant",)),
    Topic(GPS_SENT, "gps", "onboard", ("ground",)),
    Topic(GPS, "gps", "ground", ()),
    Topic(REF_SENT, "ref", "ground", ("onboard",)),
    Topic(REF, "ref", "onboard", ()),
    Topic(GPS_LOST, "lost", "ground", ()),
    Topic(REF_LOST, "lost", "onboard", ()),
    Topic(UP_STATS, "link_stats", "ground", ()),
    Topic(DOWN_STATS, "link_stats", "onboard", ()),
    Topic(FAULTS_AIR, "fault", "onboard", ("launcher",)),
    Topic(FAULTS_PLANT, "fault", "plant", ("launcher",)),
    Topic(FAULTS_GROUND, "fault", "ground", ("launcher",)),
    Topic(DELAY, "delay", "ground", ()),
    Topic(FAULTS_RUN, "fault", "launcher", ()),
    Topic(REPORT_PLANT, "series", "plant", ("launcher",)),
    Topic(REPORT_ONBOARD, "series", "onboard", ("launcher",)),
    Topic(MAV_TARGET, "ref", MAVLINK, ("ground",)),  # read by the ground's seat (services/mavlink/relay.py)
    *(Topic(tap(s), "tap", s, ("logger",)) for s in ("plant", "onboard", "ground")),
)}

TAP_KEYS = tuple(t.suffix for t in TOPICS.values() if t.kind == "tap")
LINKS = {"up": (GPS_SENT, GPS), "down": (REF_SENT, REF)}  # direction -> (sent side, delivered side)
LOST = {"up": GPS_LOST, "down": REF_LOST}
STATS = {"up": UP_STATS, "down": DOWN_STATS}


def ctl(service: str) -> str:
    return f"{CTL}/{service}"


def report(service: str) -> str:
    return f"report/{service}"


def kind_of(suffix: str) -> str | None:
    """Message kind of a key suffix, or None when the run has no such key."""
    if suffix.startswith(CTL + "/"):
        return "status"
    topic = TOPICS.get(suffix)
    return topic.kind if topic else None


def published_by(service: str) -> list[str]:
    """The data keys `service` owns (its ctl/<service> status aside)."""
    return [t.suffix for t in TOPICS.values() if t.owner == service]


def read_by(service: str) -> list[str]:
    return [t.suffix for t in TOPICS.values() if service in t.readers]


# The per-tick schedule, declared once (services/schedule.py): which node steps, in which order, reading which
# keys and putting which. The in-process executor (services/inprocess.py) runs the steps of every node in this
# order; the mesh executor (services/mesh/executor.py) runs one node's steps in this order and gets its inputs off
# the mesh. A port's `wait` says which of a key's messages a step at tick k needs (in lockstep, what it awaits):
TICK = "tick"  # the message of tick k (seq k)
ACTUATION = "actuation"  # the command computed actuation_delay ticks earlier (seq k - actuation_delay)
VISIBLE = "visible"  # every delivery that can be visible at tick k (the link's receiving end, its lookahead)


@dataclass(frozen=True)
class Port:
    key: str
    wait: str  # TICK, ACTUATION or VISIBLE


@dataclass(frozen=True)
class Step:
    node: str  # the service whose node steps
    name: str  # the node's method: name(k, {key: input}) -> [(key, message), ...]
    inputs: tuple[Port, ...]
    outputs: tuple[str, ...]
    sampled: bool = False  # steps every gps_every ticks (the ground's sampling), else every tick


# Tick k: the plant's pose at t_k; the ground's sample (its path message is never visible before t_{k+1}, so it
# commutes with the onboard's step, docs/conventions.md); the onboard's command and GPS fix; the plant flies the
# command that takes effect now.
SCHEDULE: tuple[Step, ...] = (
    Step("plant", "pose", (), (POSE,)),
    Step("ground", "sample", (Port(GPS, VISIBLE),), (REF_SENT, DELAY, FAULTS_GROUND), sampled=True),
    Step("onboard", "tick", (Port(POSE, TICK), Port(REF, VISIBLE)), (CMD, GPS_SENT, FAULTS_AIR)),
    Step("plant", "fly", (Port(CMD, ACTUATION),), ()),
)


def steps_of(node: str) -> tuple[Step, ...]:
    return tuple(s for s in SCHEDULE if s.node == node)


def link_at(node: str) -> str | None:
    """The link direction whose receiving end runs in `node` (its delivered side is the node's own key)."""
    for direction, (_, delivered) in LINKS.items():
        if TOPICS[delivered].owner == node:
            return direction
    return None
