"""The in-process loop: the plant, onboard, ground and link cores composed in one process.

It is the correctness reference for the mesh (which must reproduce it to 1e-9 m) and its performance baseline.
Per control tick k (t_k = k dt), in this order:
  1. the plant's pose at t_k;
  2. every link delivery that becomes visible at tick k is handed to its receiver (ground: GPS, onboard: path);
  3. every gps_every ticks (the ground's sampling time) the ground sends its path sample + compensation for t_k
     down the link;
  4. the onboard computes the command from the pose and the freshest path it holds, and sends a GPS fix up;
  5. the plant flies one tick with the command computed `actuation_delay` ticks earlier (trim before that).
Steps 2-4 commute: a message sent at t_k is never visible before t_{k+1} (docs/conventions.md).
"""
from __future__ import annotations

import numpy as np

from services import compose, graph, messages, parts, reports
from services.clock import to_ns, wall_seconds
from services.link.delivery import LinkReceiver
from services.metrics import tracking_error
from services.options import RunOptions
from services.plant.model import world_velocity
from services.state import N_STATE, SERIES

def to_series(opts: RunOptions, rows: np.ndarray, cn: np.ndarray) -> dict:
    """The time series (columns services.state.SERIES) from the plant's per-tick rows (reports.PLANT_COLUMNS) and
    the compensation the onboard applied: one definition for the in-process loop and the mesh (mesh_run.py)."""
    cols = dict(zip(reports.PLANT_COLUMNS, rows.T))
    states = rows[:, 1:1 + N_STATE]
    path = opts.path
    desired = np.array([path.sample(tk)[0] for tk in cols["t"]]).reshape(-1, 3)
    vel = np.array([world_velocity(st) for st in states]).reshape(-1, 3)
    cols.update(x_d=desired[:, 0], y_d=desired[:, 1], z_d=desired[:, 2], vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2],
                cn_x=cn[:, 0], cn_y=cn[:, 1])
    return {name: np.ascontiguousarray(cols[name]) for name in SERIES}


class Observer:
    """Sees every message the mesh would carry, with the time it would appear there (`on(suffix, msg, t_ns)`):
    how services.analysis.synth writes an MCAP log of an in-process run. The base class ignores them."""

    def on(self, suffix: str, msg, t_ns: int) -> None:
        pass


def _through(rx: LinkReceiver, msg, tap: Observer | None) -> None:
    """One message over one link direction, as the mesh's receiving end (services/mesh/linkend.py) handles it."""
    sent, delivered = graph.LINKS[rx.direction]
    copies = rx.arrive(msg, len(messages.encode(msg)))
    if tap is not None:
        tap.on(sent, msg, msg.stamp_ns)
        for t_d_ns in copies:
            tap.on(delivered, msg, t_d_ns)
        if not copies:
            tap.on(graph.LOST[rx.direction], rx.lost_notice(msg), msg.stamp_ns)
        if rx.stats_due():
            tap.on(graph.STATS[rx.direction], rx.stats_message(msg.stamp_ns), msg.stamp_ns)


def _faults(new: list, suffix: str, faults: list, tap: Observer | None) -> None:
    faults += new
    if tap is not None:
        for f in new:
            tap.on(suffix, f, f.stamp_ns)


def fault_list(faults) -> list[dict]:
    """summary.json's `faults`: every change of fault state, in time order (Fault messages in)."""
    rows = [{"t": round(f.stamp_ns * 1e-9, 6), "source": f.source, "what": f.what} for f in faults]
    return sorted(rows, key=lambda r: r["t"])


def run(opts: RunOptions, tap: Observer | None = None) -> tuple[dict, dict]:
    """Fly the run; returns (summary, time series as a dict of numpy arrays)."""
    plant, onboard, ground = compose.make_cores(opts)
    link_up, link_down = compose.make_links(opts)
    up, down = compose.make_receivers(opts, link_up, link_down)
    n = opts.n_ticks
    rows = np.empty((n, reports.PLANT_ROW))
    cn = np.empty((n, 2))
    faults: list = []
    dt = opts.dt
    in_flight = [plant.hold_command()] * opts.actuation_delay  # trim until the first command takes effect
    t0 = wall_seconds()
    for k in range(n):
        t = k * dt
        pose = plant.pose()
        if tap is not None:
            tap.on(graph.POSE, pose, pose.stamp_ns)
        for msg, t_d_ns in up.due_timed(k):
            ground.on_gps(msg, t_d_ns)
        for msg, t_d_ns in down.due_timed(k):
            onboard.on_ref(msg, k, t_d_ns)
        if k % opts.gps_every == 0:  # the ground samples at the GPS rate
            _through(down, ground.tick(k), tap)
            _faults(ground.take_faults(), graph.FAULTS_GROUND, faults, tap)
            if tap is not None and ground.estimate is not None:
                tap.on(graph.DELAY, ground.estimate, to_ns(t))
        cmd, gps = onboard.tick(k, pose)
        if onboard.faults:
            _faults(onboard.take_faults(), graph.FAULTS_AIR, faults, tap)
        if tap is not None:
            tap.on(graph.CMD, cmd, cmd.stamp_ns)
        if gps is not None:
            _through(up, gps, tap)
        in_flight.append(cmd)
        cmd = in_flight.pop(0)  # the command that takes effect now
        rows[k] = (t, *plant.state, cmd.lat, cmd.lon, cmd.col, cmd.ped)
        cn[k] = (onboard.ref.cn_x, onboard.ref.cn_y)
        plant.advance(cmd)
    wall = wall_seconds() - t0
    if tap is not None:  # the receiving ends' final reports, as the mesh services send them
        for rx in (up, down):
            tap.on(graph.STATS[rx.direction], rx.stats_message(rx.last_stamp_ns), rx.last_stamp_ns)
        t_end = to_ns((n - 1) * dt)
        for service, columns, data in (("plant", reports.PLANT_COLUMNS, rows), ("onboard", reports.ONBOARD_COLUMNS, cn)):
            for part in reports.split(service, columns, data, t_end):
                tap.on(graph.report(service), part, t_end)
    series = to_series(opts, rows, cn)
    summary = make_summary(opts, series, wall, "in-process")
    summary["link"] = {"up": link_up.stats_dict(), "down": link_down.stats_dict()}
    summary["faults"] = fault_list(faults)
    if ground.rct is not None:
        summary["rct"] = {"fixes_used": ground.fixes_used, **parts.report(ground.rct)}  # the compensator's
    summary.update(ground.report())
    return summary, series


def make_summary(opts: RunOptions, series: dict, wall_s: float, mode: str) -> dict:
    desired = np.column_stack([series["x_d"], series["y_d"]])
    actual = np.column_stack([series["x"], series["y"]])
    sim_s = len(series["t"]) * opts.dt
    return {
        "scenario": opts.scenario,
        "controller": opts.controller,
        "delay_s": delay_s(opts),
        "seed": opts.seed,
        "mode": mode,
        "clock": opts.clock,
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
