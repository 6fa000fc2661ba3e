"""The one definition of every message type: wire codec (JSON), validation and JSON Schema.

Each type is a msgspec Struct. `encode` gives the wire bytes (the logger writes those same bytes to MCAP),
`decode(kind, data)` validates and raises MessageError with the reason, `json_schema(kind)` is what the logger
registers as the channel's `jsonschema`. Floats must be finite: JSON has no NaN, and a NaN command must never fly.
"""
from __future__ import annotations

import math
import operator
import typing

import msgspec

from services import graph, state


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type."""


class _Msg(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    stamp_ns: int  # sender's time in the run clock, ns
    seq: int  # sender's sequence number on this key, from 0

    def __post_init__(self):
        if self.seq < 0:
            raise ValueError(f"seq must be >= 0, got {self.seq}")
        values = float_values(self)  # one C-level sum over the float fields: non-finite iff some field is
        if values is None or not math.isfinite(sum(values)):
            for name in self.__struct_fields__:
                value = getattr(self, name)
                if isinstance(value, float) and not math.isfinite(value):
                    raise ValueError(f"field {name!r} must be finite, got {value}")

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "__post_init__" not in cls.__dict__:  # a type with a check of its own calls _Msg's itself (Tap)
            cls.__post_init__ = _finite_check(cls)


def _finite_check(cls):
    """The check above for one message type, as one expression over its float fields (it runs for every message
    built or decoded, and this costs a third of the generic one): the same verdicts, since a sum of floats is
    finite iff each is (an overflow falls to the generic check, which decides). A type with a field that might
    hold a float another way (a union) keeps the generic check."""
    names = {}
    for klass in reversed(cls.__mro__):
        names.update(getattr(klass, "__annotations__", {}))
    kinds = {name: t if isinstance(t, str) else getattr(t, "__name__", repr(t)) for name, t in names.items()}
    if not all(k in ("float", "int", "str", "bytes", "bool") or k.startswith("list[") for k in kinds.values()):
        return _Msg.__post_init__
    floats = " + ".join(f"self.{name}" for name, k in kinds.items() if k == "float") or "0.0"
    code = f"def __post_init__(self):\n    if self.seq < 0 or not _isfinite({floats}):\n        _generic(self)\n"
    scope = {"_isfinite": math.isfinite, "_generic": _Msg.__post_init__}
    exec(code, scope)  # noqa: S102 - generated from the type's own field names, nothing from outside
    return scope["__post_init__"]


def float_values(msg) -> tuple | None:
    """The values of `msg`'s float fields in one C-level pass (the fast path of every check on them); None when
    some field's type might hold a float another way (a union), so the caller must look field by field."""
    getter = _FLOAT_GETTERS.get(type(msg), _UNSEEN)
    if getter is _UNSEEN:
        getter = _FLOAT_GETTERS[type(msg)] = _float_getter(type(msg))
    return None if getter is None else getter(msgspec.structs.astuple(msg))


_FLOAT_GETTERS: dict = {}  # message type -> its float fields' getter (None: look field by field)
_UNSEEN = object()


def _float_getter(cls):
    fields = msgspec.structs.fields(cls)
    if not all(f.type in (float, int, str, bytes, bool) or typing.get_origin(f.type) is list for f in fields):
        return None
    idx = [i for i, f in enumerate(fields) if f.type is float]
    return operator.itemgetter(*idx, *idx[:1]) if idx else (lambda t: ())  # at least two items: always a tuple


# The true plant state at stamp: the fields of services.state.State, in its order and units. They may be given by
# position, Pose(*state, stamp_ns=.., seq=..): the plant builds one every tick.
Pose = msgspec.defstruct("Pose", [(name, float) for name in state.STATE_NAMES], bases=(_Msg,), tag="pose",
                         kw_only=False, module=__name__,
                         namespace={"__doc__": "True plant state at stamp (services.state.State): "
                                    + ", ".join(f"{n} [{u}]" for n, u, _ in state.STATE_FIELDS) + "."})


class Cmd(_Msg, tag="cmd"):
    """Actuator command (rad): lateral and longitudinal cyclic, collective, pedal."""

    lat: float
    lon: float
    col: float
    ped: float


class Gps(_Msg, tag="gps"):
    """GPS fix: world position (NED, m) and velocity (m/s) measured at stamp.

    It echoes what the onboard flew at that tick: the compensation C_N it applied (m), the weight `comp` in [0, 1]
    it gave the ground's compensation (1 = as sent, 0 = failsafe, between = fading out or ramping back in) and the
    stamp of the path message it flew (0 before the first). The ground learns only from fixes flown with its own
    compensation (no wind-up through outages)."""

    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    cn_x: float = 0.0
    cn_y: float = 0.0
    comp: float = 1.0
    ref_stamp_ns: int = -1
    # The last path message to arrive before this fix: its stamp (ground's clock) and its arrival time (this
    # clock); with the fix's own stamp and its arrival at the ground, the four stamps of an NTP exchange.
    rx_ref_stamp_ns: int = -1
    rx_ref_ns: int = -1
    age_ns: int = 0  # how old position and velocity are when sent (GPS latency; more through a dropout)


# Ground -> helicopter, in wire order: the desired position (NED, m) and horizontal velocity (m/s), the compensation
# C_N (m) and its rate (m/s), and rct-da's preview (at_ns: the helicopter-clock time the sample is for, -1: fly it
# now). Built from this list, as Pose is, rather than a class body: its fields would repeat the shape of Gps's.
Ref = msgspec.defstruct(
    "Ref", [("x_d", float), ("y_d", float), ("z_d", float), ("vx_d", float), ("vy_d", float),
            ("cn_x", float, 0.0), ("cn_y", float, 0.0), ("cn_dot_x", float, 0.0), ("cn_dot_y", float, 0.0),
            ("at_ns", int, -1)],
    bases=(_Msg,), tag="ref", module=__name__,
    namespace={"__doc__": "Ground -> helicopter: the desired path at stamp plus the RCT compensation C_N and its rate "
               "(eq. 16)."})


class Lost(_Msg, tag="lost"):
    """The link's verdict that a sent message was not delivered (loss, queue overflow or outage).

    stamp_ns is the lost message's send time; lost_seq its sequence number on the sent-side key. Receivers in
    lockstep need it to know that nothing more is coming for that message."""

    lost_seq: int


class LinkStats(_Msg, tag="link_stats"):
    """Per-direction link statistics, cumulative since the start of the run."""

    direction: str
    sent: int
    delivered: int
    dropped: int
    duplicated: int
    reordered: int
    mean_delay_s: float
    hist_edges_s: list[float]
    hist_counts: list[int]


class Fault(_Msg, tag="fault"):
    """A change of fault state, at stamp: `source` is a service or a link direction, `what` says what happened
    (e.g. "down link silent 0.50 s: failsafe, flying the mission on PD", "ground lost (killed by SIGKILL)")."""

    source: str
    what: str


class Series(_Msg, tag="series"):
    """A part of a service's per-tick record of the run, sent at its end (the launcher's summary needs no shared
    disk): rows first_row .. first_row + rows - 1 of `total`, each len(columns) float64 values, row-major,
    little-endian, base64 in JSON. Parts stay under one zenoh batch (low-latency transport does not fragment)."""

    service: str
    columns: list[str]
    first_row: int
    rows: int
    total: int
    data: bytes
class DelayEstimate(_Msg, tag="delay"):
    """The ground's Kalman estimate of the link (services/ground/delay_estimator.py), with 1-sigma uncertainties:
    clock offset (s) and drift (ppm) of the ground's clock against the helicopter's, each direction's mean delay
    and jitter (s), and the playout delay (s) the ground previews the path by."""

    offset_s: float
    offset_std_s: float
    drift_ppm: float
    drift_std_ppm: float
    up_delay_s: float
    up_delay_std_s: float
    up_jitter_s: float
    down_delay_s: float
    down_delay_std_s: float
    down_jitter_s: float
    playout_s: float
    samples: int


class Status(_Msg, tag="status"):
    """Control plane: a service's state ('ready', 'running', 'done', 'error') and a message."""

    service: str
    state: str
    message: str = ""
    t: float = 0.0  # the service's run time at this status (progress)


class Tap(_Msg, tag="tap"):
    """Sim clock: messages one service put on its tapped keys (graph.TAPPED), in the order it put them, for the
    logger: per message the key suffix, the attachment time (ns) and the payload bytes as put."""

    service: str
    keys: list[str]
    t_ns: list[int]
    data: list[bytes]

    def __post_init__(self):
        super().__post_init__()
        if not len(self.keys) == len(self.t_ns) == len(self.data):
            raise ValueError(f"{len(self.keys)} keys, {len(self.t_ns)} times and {len(self.data)} payloads")


KINDS: dict[str, type[_Msg]] = {
    "pose": Pose,
    "cmd": Cmd,
    "gps": Gps,
    "ref": Ref,
    "lost": Lost,
    "link_stats": LinkStats,
    "fault": Fault,
    "series": Series,
    "delay": DelayEstimate,
    "status": Status,
    "tap": Tap,
}

_encoder = msgspec.json.Encoder()
_decoders = {kind: msgspec.json.Decoder(cls) for kind, cls in KINDS.items()}


def encode(msg: _Msg) -> bytes:
    return _encoder.encode(msg)


def decode(kind: str, data: bytes | bytearray | memoryview) -> _Msg:
    try:
        decoder = _decoders[kind]
    except KeyError:
        raise MessageError(f"unknown message kind {kind!r}") from None
    try:
        return decoder.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as exc:
        raise MessageError(f"bad {kind} message: {exc}") from None


def json_schema(kind: str) -> dict:
    """JSON Schema of one message kind, self-contained (no $ref), for MCAP channels."""
    cls = KINDS[kind]
    schema = msgspec.json.schema(cls)
    defs = schema.pop("$defs", {})
    if "$ref" in schema:
        schema = defs[schema["$ref"].split("/")[-1]]
    schema = dict(schema)
    schema["title"] = f"rotorlink.{cls.__name__}"
    # msgspec writes the tag field as a bare enum; viewers (Foxglove, Lichtblick) read each property's `type`.
    schema["properties"] = {name: _typed(prop) for name, prop in schema["properties"].items()}
    return schema


def _typed(prop: dict) -> dict:
    if "type" in prop or "enum" not in prop:
        return prop
    kinds = {type(v) for v in prop["enum"]}
    if kinds != {str}:
        raise TypeError(f"enum of {kinds} has no single JSON type")
    return {"type": "string", **prop}


# Key suffix (after rotorlink/<run>/) -> message kind, from the run's graph.
KEY_KINDS: dict[str, str] = {suffix: topic.kind for suffix, topic in graph.TOPICS.items()}


def key(run: str, suffix: str) -> str:
    return f"rotorlink/{run}/{suffix}"


def kind_for_key(full_key: str) -> str | None:
    """Message kind of a full key expression, or None when the key is not one of the run's data keys."""
    parts = full_key.split("/", 2)
    if len(parts) < 3 or parts[0] != "rotorlink":
        return None
    return graph.kind_of(parts[2])
