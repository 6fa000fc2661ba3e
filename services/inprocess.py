"""The in-process executor: every node of the schedule (graph.SCHEDULE, services/schedule.py) in one process.

It is the correctness reference for the mesh (which must reproduce it to 1e-9 m) and its performance baseline.
Per control tick k it runs the schedule's steps in order, each with its inputs from the steps before it: the
plant's pose at t_k; every gps_every ticks the ground's sample (the path message goes down the link); the onboard's
command and GPS fix (up the link); the plant flies the command of tick k - actuation_delay (trim before that). A
message sent over the link goes through its receiving end (schedule.LinkNode) at once, and is the reader's input
from the tick it becomes visible (docs/schedule.md).
"""
from __future__ import annotations

import numpy as np

from services import compose, graph, jit, messages, parts, reports
from services.clock import to_ns, wall_seconds
from services.metrics import tracking_error
from services.options import RunOptions
from services.plant.model import world_velocity
from services.schedule import GroundNode, LinkNode, OnboardNode, PlantNode
from services.state import N_STATE, SERIES

def to_series(opts: RunOptions, rows: np.ndarray, cn: np.ndarray, compiled: bool = False) -> dict:
    """The time series (columns services.state.SERIES) from the plant's per-tick rows (reports.PLANT_COLUMNS) and
    the compensation the onboard applied: one definition for the in-process loop and the mesh (mesh_run.py).
    compiled: the world velocities, and a path's positions where it has them, by compiled kernels (the same
    bits, services/jit.py)."""
    cols = dict(zip(reports.PLANT_COLUMNS, rows.T))
    states = rows[:, 1:1 + N_STATE]
    path = opts.path
    positions = getattr(path, "positions", None) if compiled else None
    if positions is not None:
        desired = positions(cols["t"])
    else:
        desired = np.array([path.sample(tk)[0] for tk in cols["t"].tolist()]).reshape(-1, 3)
    if compiled:
        from services.plant.kernel import world_velocities

        vel = world_velocities(states)
    else:
        vel = np.array([world_velocity(st) for st in states.tolist()]).reshape(-1, 3)
    cols.update(x_d=desired[:, 0], y_d=desired[:, 1], z_d=desired[:, 2], vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2],
                cn_x=cn[:, 0], cn_y=cn[:, 1])
    return {name: np.ascontiguousarray(cols[name]) for name in SERIES}


class Observer:
    """Sees every message the mesh would carry, with the time it would appear there (`on(suffix, msg, t_ns)`):
    how services.analysis.synth writes an MCAP log of an in-process run. The base class ignores them."""

    def start(self, nodes: dict) -> None:
        """Once, before the first tick: the run's nodes by service (services.schedule), for a tap that must see a
        core's own state as the run goes (a test, a benchmark), not only its messages."""

    def on(self, suffix: str, msg, t_ns: int) -> None:
        pass


def fault_list(faults) -> list[dict]:
    """summary.json's `faults`: every change of fault state, in time order (Fault messages in)."""
    rows = [{"t": round(f.stamp_ns * 1e-9, 6), "source": f.source, "what": f.what} for f in faults]
    return sorted(rows, key=lambda r: r["t"])


_LATEST, _MAIL, _FAULT, _LINK = "latest", "mail", "fault", "link"  # where an output goes in process
_TAP = ("tap", None)  # read by no step in process: only the tap sees it


def make_nodes(opts):
    """The run's nodes by service, and its two link ends by direction (services.schedule)."""
    plant, onboard, ground = compose.make_cores(opts)
    link_up, link_down = compose.make_links(opts)
    up, down = compose.make_receivers(opts, link_up, link_down)
    nodes = {"plant": PlantNode(plant, opts), "onboard": OnboardNode(onboard, opts), "ground": GroundNode(ground, opts)}
    return nodes, {"up": LinkNode(up, opts), "down": LinkNode(down, opts)}


def _wiring(nodes: dict, links: dict, faults: list):
    """Each step's inputs, one dict for the whole run, and where each output goes. A TICK input is set in its
    reader's dict by the step that puts it; an ACTUATION input is a list its producer appends to, emptied after
    the reader's step; a VISIBLE input is read off its link end before the step. Nothing is built per tick."""
    route: dict = {key: (_FAULT, faults) for key in graph.FAULTS}
    route.update((end.sent, (_LINK, end)) for end in links.values())
    due = {end.delivered: end.due for end in links.values()}
    plan = []
    for step in graph.SCHEDULE:
        inputs: dict = {}
        visible, mail = [], []
        for p in step.inputs:
            if p.key in route and p.wait != graph.VISIBLE:
                raise ValueError(f"graph.SCHEDULE: {p.key} is read by two steps (one reader per key in process)")
            if p.wait == graph.TICK:
                route[p.key] = (_LATEST, inputs)
            elif p.wait == graph.ACTUATION:
                inputs[p.key] = box = []
                route[p.key] = (_MAIL, box)
                mail.append(box)
            else:
                visible.append((p.key, due[p.key]))
        plan.append((step.sampled, getattr(nodes[step.node], step.name), inputs, visible, mail))
    return plan, route


def run(opts: RunOptions, tap: Observer | None = None) -> tuple[dict, dict]:
    """Fly the run; returns (summary, time series as a dict of numpy arrays)."""
    nodes, links = make_nodes(opts)
    faults: list = []
    plan, route = _wiring(nodes, links, faults)
    between = [p for p in plan if not p[0]]  # the ticks between two of the ground's samples run these steps
    get = route.get
    n, dt, every = opts.n_ticks, opts.dt, opts.gps_every
    if tap is not None:
        tap.start(nodes)
    t0 = wall_seconds()
    for k in range(n):
        for _, step, inputs, visible, mail in (between if k % every else plan):
            for key, due in visible:
                inputs[key] = due(k)
            out = step(k, inputs)
            for box in mail:
                box.clear()
            for key, msg in out:
                how, where = get(key, _TAP)
                if how is _LATEST:
                    where[key] = msg
                elif how is _MAIL:
                    where.append(msg)
                elif how is _FAULT:
                    where.append(msg)
                    if tap is not None:
                        tap.on(key, msg, msg.stamp_ns)
                    continue
                elif how is _LINK:  # over the link, as the mesh's receiving end (services/mesh/linkend.py) has it
                    if tap is not None:
                        tap.on(key, msg, msg.stamp_ns)
                    nbytes = len(messages.encode(msg)) if where.sized else 0  # the wire size, where it counts
                    for suffix, copy, t_ns in where.arrive(msg, nbytes):
                        if tap is not None:
                            tap.on(suffix, copy, t_ns)
                    continue
                if tap is not None:
                    tap.on(key, msg, to_ns(k * dt))
    rows, cn = nodes["plant"].rows, nodes["onboard"].cn  # the per-tick records as arrays: in the loop's time
    wall = wall_seconds() - t0
    if tap is not None:  # the receiving ends' final reports, as the mesh services send them
        for end in links.values():
            tap.on(*end.final())
        t_end = to_ns((n - 1) * dt)
        for node in nodes.values():
            if node.report() is not None:
                suffix, columns, data = node.report()
                for part in reports.split(node.name, columns, data, t_end):
                    tap.on(suffix, part, t_end)
    series = to_series(opts, rows, cn, jit.enabled())
    summary = make_summary(opts, series, wall, "in-process")
    summary["link"] = {d: end.receiver.link.stats_dict() for d, end in links.items()}
    summary["faults"] = fault_list(faults)
    ground = nodes["ground"].core
    if ground.rct is not None:
        summary["rct"] = {"fixes_used": ground.fixes_used, **parts.report(ground.rct)}  # the compensator's
    summary.update(ground.report())
    return summary, series


def make_summary(opts: RunOptions, series: dict, wall_s: float, mode: str, sim_s: float | None = None,
                 clock: str | None = None) -> dict:
    """The summary's head. sim_s defaults to one control tick per row of `series`, clock to the options'."""
    desired = np.column_stack([series["x_d"], series["y_d"]])
    actual = np.column_stack([series["x"], series["y"]])
    sim_s = len(series["t"]) * opts.dt if sim_s is None else sim_s
    return {
        "scenario": opts.scenario,
        "controller": opts.controller,
        "delay_s": delay_s(opts),
        "seed": opts.seed,
        "mode": mode,
        "clock": opts.clock if clock is None else clock,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "speed_factor": sim_s / wall_s if wall_s > 0 else None,
        "error_cm": tracking_error(desired, actual),
        "options": opts.to_tree(),
    }


def delay_s(opts: RunOptions):
    """The fixed link delay: one number when both directions agree, else {"up": .., "down": ..}."""
    up, down = opts.link.up.delay, opts.link.down.delay
    return up if up == down else {"up": up, "down": down}
