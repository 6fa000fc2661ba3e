"""Pure core of the live view: run messages in, Foxglove channel messages out (topic, JSON bytes).

The same core feeds the live server (services/viewer/service.py) and the logger's MCAP, so the /view/* topics,
schemas and payloads are the same in both and one layout opens either. No zenoh, no clock: times come from the
messages (stamp = sender's run time, attachment t_ns = when the message appeared, delivery time on a link).

Frames: "world" is the plant's NED frame (positions as-is, m); "heli" the body frame (from the pose's ZYX Euler
angles); "map" is world turned upside down (180 deg about north), so the 3-D view shows altitude up.
`map -> world` never changes and has a topic of its own (/view/tf_static): a viewer that seeks in a recording gets
the latest message of each topic, so the static transform must not be buried under the per-tick ones.
"""
from __future__ import annotations

import math

import msgspec

from services import graph
from services.logger.foxglove import FRAME_ID as WORLD, euler_zyx_to_quaternion
from services.viewer import schemas as S

PREFIX = "/view/"
SCENE, TF, TF_STATIC = "/view/scene", "/view/tf", "/view/tf_static"
POSE, TRACK = "/view/pose", "/view/track"
CMD, CN, CN_APPLIED, FAULT, LOG = "/view/cmd", "/view/cn", "/view/cn_applied", "/view/fault", "/view/log"
LINK = {d: f"/view/link/{d}" for d in graph.LINKS}  # per delivered or lost message: delay and loss so far
LINK_STATS = {d: f"/view/link/{d}/stats" for d in graph.LINKS}  # the link's own cumulative statistics
HELI, MAP = "heli", "map"

_link = S.flat("rotorlink.view.Link", "t", "delay_ms", "sent", "lost", "loss_pct")
_stats = S.flat("rotorlink.view.LinkStats", "t", "sent", "delivered", "dropped", "duplicated", "reordered",
                "mean_delay_ms")
CHANNELS: dict[str, dict] = {  # topic -> JSON schema (its title is the schema name)
    SCENE: S.SCENE_UPDATE,
    TF: S.FRAME_TRANSFORM,
    TF_STATIC: S.FRAME_TRANSFORM,
    POSE: S.POSE_IN_FRAME_SCHEMA,
    TRACK: S.flat("rotorlink.view.Track", "t", "x", "y", "z", "x_d", "y_d", "z_d", "ex_cm", "ey_cm", "ez_cm",
                  "exy_cm"),  # position (NED, m), desired position, tracking error desired - actual (cm)
    CMD: S.flat("rotorlink.view.Cmd", "t", "lat", "lon", "col", "ped"),
    CN: S.flat("rotorlink.view.Cn", "t", "cn_x", "cn_y", "cn_dot_x", "cn_dot_y"),
    CN_APPLIED: S.flat("rotorlink.view.CnApplied", "t", "cn_x", "cn_y", "comp"),
    **{LINK[d]: _link for d in graph.LINKS},
    **{LINK_STATS[d]: _stats for d in graph.LINKS},
    FAULT: S.flat("rotorlink.view.Fault", "t", "n", strings=("source", "what", "key")),
    LOG: S.LOG,
}

SCENE_PERIOD_S = 2.0  # run seconds between scene and static transform updates (a live late joiner waits this long)
PATH_POINTS = 200
WARNING = 3  # foxglove.Log level

_enc = msgspec.json.Encoder()
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}


def _stamp(ns: int) -> dict:
    sec, nsec = divmod(max(ns, 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _color(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(ns: int, frame: str, ident: str, *, cubes=(), arrows=(), lines=(), locked=False) -> dict:
    return {"timestamp": _stamp(ns), "frame_id": frame, "id": ident, "lifetime": _stamp(0), "frame_locked": locked,
            "metadata": [], "arrows": list(arrows), "cubes": list(cubes), "spheres": [], "cylinders": [],
            "lines": list(lines), "triangles": [], "texts": [], "models": []}


class _LinkCount:
    """From sequence numbers, so a thinned stream still counts right: `sent` = messages the sender sent so far
    (highest sender seq seen, delivered or lost, + 1), `lost` = Lost notices so far (their own seq + 1)."""

    __slots__ = ("sent", "lost", "delay_ms")

    def __init__(self):
        self.sent = self.lost = 0
        self.delay_ms = 0.0


class ViewCore:
    """`feed(suffix, msg, t_ns)` -> [(topic, json bytes)] for one decoded run message; other keys give [].

    `tick_every` N > 1 keeps the per-tick channels (pose and commands) to every N-th tick by seq: the logger's
    setting, as its log already holds every tick on the raw keys."""

    def __init__(self, path, run_seconds: float, scene_period_s: float = SCENE_PERIOD_S, tick_every: int = 1):
        self.path = path
        self.scene_period_s = scene_period_s
        self.tick_every = tick_every
        n = PATH_POINTS
        pts = [path.sample(run_seconds * i / (n - 1))[0] for i in range(n)]
        self._path_points = [{"x": x, "y": y, "z": z} for x, y, z in pts]
        self._next_scene = -math.inf
        self._links = {d: _LinkCount() for d in graph.LINKS}
        self.faults = 0
        delivered = {dst: d for d, (_src, dst) in graph.LINKS.items()}
        lost = {key: d for d, key in graph.LOST.items()}
        stats = {key: d for d, key in graph.STATS.items()}
        self._handlers = {graph.POSE: self._pose, graph.CMD: self._cmd, graph.REF_SENT: self._cn,
                          graph.GPS_SENT: self._cn_applied}
        for key in graph.FAULTS:
            self._handlers[key] = lambda m, t, key=key: self._fault(m, key)
        for key, d in delivered.items():
            self._handlers[key] = lambda m, t, key=key, d=d: self._delivered(d, m, t)
        for key, d in lost.items():
            self._handlers[key] = lambda m, t, d=d: self._lost(d, m)
        for key, d in stats.items():
            self._handlers[key] = lambda m, t, d=d: self._stats(d, m)

    def feed(self, suffix: str, msg, t_ns: int) -> list[tuple[str, bytes]]:
        handler = self._handlers.get(suffix)
        if handler is None:
            return []
        return handler(msg, t_ns)

    # --- per key ------------------------------------------------------------------------------------------
    def _pose(self, p, t_ns):
        if p.seq % self.tick_every:
            return []
        ns = p.stamp_ns
        t = ns * 1e-9
        (xd, yd, zd), _, _ = self.path.sample(t)
        qx, qy, qz, qw = euler_zyx_to_quaternion(p.phi, p.theta, p.psi)
        ts = _stamp(ns)
        pos = {"x": p.x, "y": p.y, "z": p.z}
        quat = {"x": qx, "y": qy, "z": qz, "w": qw}
        ex, ey, ez = 100.0 * (xd - p.x), 100.0 * (yd - p.y), 100.0 * (zd - p.z)
        out = [
            (TF, _enc.encode({"timestamp": ts, "parent_frame_id": WORLD, "child_frame_id": HELI,
                              "translation": pos, "rotation": quat})),
            (POSE, _enc.encode({"timestamp": ts, "frame_id": WORLD, "pose": {"position": pos, "orientation": quat}})),
            (TRACK, _enc.encode({"t": t, "x": p.x, "y": p.y, "z": p.z, "x_d": xd, "y_d": yd, "z_d": zd,
                                 "ex_cm": ex, "ey_cm": ey, "ez_cm": ez, "exy_cm": math.hypot(ex, ey)})),
        ]
        if t >= self._next_scene:
            self._next_scene = t + self.scene_period_s
            out.extend(self._scene(ns))
        return out

    def _scene(self, ns: int):
        ts = _stamp(ns)
        flip = {"timestamp": ts, "parent_frame_id": MAP, "child_frame_id": WORLD,
                "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}}
        path = {"type": 0, "pose": _ORIGIN, "thickness": 0.02, "scale_invariant": False,
                "points": self._path_points, "color": _color(0.2, 0.8, 0.2), "colors": [], "indices": []}
        body = {"pose": _ORIGIN, "size": {"x": 0.3, "y": 0.08, "z": 0.1}, "color": _color(0.9, 0.3, 0.1)}
        rotor = {"pose": {"position": {"x": 0.0, "y": 0.0, "z": -0.08}, "orientation": _IDENTITY},
                 "size": {"x": 0.5, "y": 0.5, "z": 0.005}, "color": _color(0.6, 0.6, 0.6, 0.5)}
        nose = {"pose": _ORIGIN, "shaft_length": 0.2, "shaft_diameter": 0.02, "head_length": 0.06,
                "head_diameter": 0.05, "color": _color(1.0, 0.9, 0.1)}
        scene = {"deletions": [], "entities": [
            _entity(ns, WORLD, "desired path", lines=[path]),
            _entity(ns, HELI, "helicopter", cubes=[body, rotor], arrows=[nose], locked=True),
        ]}
        return [(TF_STATIC, _enc.encode(flip)), (SCENE, _enc.encode(scene))]

    def _cmd(self, c, t_ns):
        if c.seq % self.tick_every:
            return []
        return [(CMD, _enc.encode({"t": c.stamp_ns * 1e-9, "lat": c.lat, "lon": c.lon, "col": c.col,
                                   "ped": c.ped}))]

    def _cn(self, r, t_ns):
        return [(CN, _enc.encode({"t": r.stamp_ns * 1e-9, "cn_x": r.cn_x, "cn_y": r.cn_y,
                                  "cn_dot_x": r.cn_dot_x, "cn_dot_y": r.cn_dot_y}))]

    def _cn_applied(self, g, t_ns):
        return [(CN_APPLIED, _enc.encode({"t": g.stamp_ns * 1e-9, "cn_x": g.cn_x, "cn_y": g.cn_y,
                                          "comp": g.comp}))]

    def _delivered(self, d: str, msg, t_ns: int):
        c = self._links[d]
        c.sent = max(c.sent, msg.seq + 1)
        c.delay_ms = (t_ns - msg.stamp_ns) * 1e-6  # attachment = delivery time, stamp = send time
        return [self._link_msg(d, t_ns)]

    def _lost(self, d: str, m):
        c = self._links[d]
        c.sent = max(c.sent, m.lost_seq + 1)
        c.lost = max(c.lost, m.seq + 1)
        return [self._link_msg(d, m.stamp_ns)]

    def _link_msg(self, d: str, t_ns: int):
        c = self._links[d]
        return (LINK[d], _enc.encode({"t": t_ns * 1e-9, "delay_ms": c.delay_ms, "sent": c.sent, "lost": c.lost,
                                      "loss_pct": 100.0 * c.lost / c.sent if c.sent else 0.0}))

    def _stats(self, d: str, s):
        return [(LINK_STATS[d], _enc.encode({
            "t": s.stamp_ns * 1e-9, "sent": s.sent, "delivered": s.delivered, "dropped": s.dropped,
            "duplicated": s.duplicated, "reordered": s.reordered, "mean_delay_ms": 1e3 * s.mean_delay_s}))]

    def _fault(self, f, key: str):
        self.faults += 1
        t = f.stamp_ns * 1e-9
        log = {"timestamp": _stamp(f.stamp_ns), "level": WARNING, "message": f"{f.source}: {f.what}",
               "name": key, "file": "", "line": 0}
        return [(FAULT, _enc.encode({"t": t, "n": self.faults, "source": f.source, "what": f.what, "key": key})),
                (LOG, _enc.encode(log))]

    def keys(self) -> list[str]:
        """The key suffixes the core reads (the viewer subscribes to these only)."""
        return sorted(self._handlers)
