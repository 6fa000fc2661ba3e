"""A recorded run, loaded for analysis: options from the metadata, poses and link timing as numpy columns."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import msgspec
import numpy as np

from services import graph
from services import messages
from services.analysis.fastread import Columns, read_columns
from services.logger.reader import LogFileError, read_metadata
from services.options import OptionError, RunOptions, build

LINK_KEYS = graph.LINKS  # (sent side, delivered side)
STATS = graph.STATS
RUN_FILE = "run.mcap"


class _PoseXY(msgspec.Struct):
    stamp_ns: int
    x: float
    y: float


_poses = msgspec.json.Decoder(list[_PoseXY])


@dataclass
class Run:
    path: str
    meta: dict[str, str]
    opts: RunOptions
    run_id: str
    t: np.ndarray  # pose stamps, s
    xy: np.ndarray  # (n, 2) true position, m
    xy_d: np.ndarray  # (n, 2) desired position at each stamp, m
    link: dict[str, tuple[Columns, Columns]]  # direction -> (sent side, delivered side)
    link_stats: dict[str, dict]  # direction -> last LinkStats fields
    delay_estimates: list | None = None  # rct-da: the ground's DelayEstimate messages, as dicts

    @property
    def label(self) -> str:
        base = os.path.basename(self.path)
        return os.path.basename(os.path.dirname(os.path.abspath(self.path))) if base == RUN_FILE else base


def resolve(path: str) -> str:
    """A log file, or a run directory holding run.mcap."""
    if os.path.isdir(path):
        f = os.path.join(path, RUN_FILE)
        if not os.path.isfile(f):
            raise LogFileError(f"{path}: directory without {RUN_FILE}")
        return f
    return path


def run_options(path: str) -> tuple[dict[str, str], RunOptions]:
    """A log's "run" metadata record and the options it was flown with."""
    meta = read_metadata(path).get("run")
    if meta is None or "options_json" not in meta:
        raise LogFileError(f"{path}: no 'run' metadata with options_json (not a rotorlink run log?)")
    try:
        return meta, build(json.loads(meta["options_json"]))
    except (ValueError, OptionError) as exc:
        raise LogFileError(f"{path}: bad options_json in the run metadata: {exc}") from None


def load(path: str) -> Run:
    path = resolve(path)
    meta, opts = run_options(path)
    run_id = meta.get("run", "")
    key = lambda suffix: messages.key(run_id, suffix)  # noqa: E731
    want = {key(graph.POSE): True}
    for sent, delivered in LINK_KEYS.values():
        want[key(sent)] = want[key(delivered)] = False
    for d in LINK_KEYS:
        want[key(STATS[d])] = True
    want[key(graph.DELAY)] = True
    cols = read_columns(path, want)
    pose = cols[key(graph.POSE)]
    if not len(pose):
        raise LogFileError(f"{path}: no {key('heli/pose')} messages")
    try:
        poses = _poses.decode(b"[" + b",".join(pose.data) + b"]")
    except msgspec.DecodeError as exc:
        raise LogFileError(f"{path}: bad pose payload: {exc}") from None
    t = np.array([p.stamp_ns for p in poses], dtype=np.int64) * 1e-9
    xy = np.array([(p.x, p.y) for p in poses], dtype=float)
    path_fn = opts.path.sample
    xy_d = np.array([path_fn(ti)[0][:2] for ti in t.tolist()], dtype=float)
    link = {d: (cols[key(s)], cols[key(r)]) for d, (s, r) in LINK_KEYS.items()}
    stats = {}
    for d in LINK_KEYS:
        c = cols[key(STATS[d])]
        if len(c):
            st = msgspec.structs.asdict(messages.decode("link_stats", c.data[-1]))
            stats[d] = {k: v for k, v in st.items() if k not in ("stamp_ns", "seq", "direction")}
    est = cols.get(key(graph.DELAY))
    estimates = [msgspec.structs.asdict(messages.decode("delay", b)) for b in est.data] if est and len(est) else None
    return Run(path, meta, opts, run_id, t, xy, xy_d, link, stats, estimates)
