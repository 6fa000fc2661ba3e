"""The nodes of the per-tick schedule (graph.SCHEDULE): each core behind the ports the graph declares for it.

A node's step is `step(k, inputs) -> [(key, message), ...]`: `inputs` maps each input key of the step to what the
port's wait gives (TICK: the message, ACTUATION: the commands that arrived since the last step, VISIBLE: the
(message, delivery time ns) pairs visible at tick k). The outputs are the messages the step puts, in the order the
mesh publishes them. Nodes are pure (no zenoh, no clock): the in-process executor (services/inprocess.py) and the
mesh executor (services/mesh/executor.py) drive the same ones, from the same schedule (docs/schedule.md).
"""
from __future__ import annotations

import numpy as np

from services import graph, parts
from services.graph import CMD, DELAY, FAULTS_AIR, FAULTS_GROUND, GPS, GPS_SENT, POSE, REF, REF_SENT
from services.link.delivery import LinkReceiver, lookahead_ticks
from services.plant.core import ActuationDelay
from services.reports import ONBOARD_COLUMNS, PLANT_COLUMNS, PLANT_ROW


class PlantNode:
    """`pose`: the true state at t_k. `fly`: one tick flown with the command that takes effect now; the plant owns
    the actuation delay (plant/core.py ActuationDelay). `rows`: time, state and the command flown, per tick."""

    name = "plant"

    def __init__(self, core, opts):
        self.core = core
        self.dt = opts.dt
        self.actuation = ActuationDelay(opts.actuation_delay, core.hold_command())
        self.outputs = (POSE,)
        self._rows: list[tuple] = []  # a tuple a tick (an array's row assignment costs more than the append)
        # A plant that records its rows itself (compiled) writes them into this table, `_n` of them so far.
        self._table = np.empty((opts.n_ticks, PLANT_ROW)) if core.records else None
        self._n = 0
        self.flown = core.state  # the state at the last tick flown, before the tick (what its row records)
        self.on_time = True  # that tick flew its own command (wall clock: else a deadline miss)

    def pose(self, k: int, inputs: dict) -> list:
        return [(POSE, self.core.pose())]

    def fly(self, k: int, inputs: dict) -> list:
        actuation = self.actuation
        for cmd in inputs[CMD]:
            actuation.add(cmd)
        cmd, self.on_time = actuation.take(k)
        core = self.core
        s = self.flown = core.state
        table = self._table
        if table is None:
            self._rows.append((k * self.dt, *s, cmd.lat, cmd.lon, cmd.col, cmd.ped))
            core.advance(cmd)
            return []
        n = self._n
        if n == len(table):  # a run longer than its options said (never in lockstep)
            self._table = table = np.concatenate([table, np.empty((max(n, 1), PLANT_ROW))])
        core.advance(cmd, table, n, k * self.dt)
        self._n = n + 1
        return []

    @property
    def rows(self) -> np.ndarray:
        """The ticks flown so far, one row each (reports.PLANT_COLUMNS)."""
        if self._table is not None:
            return self._table[:self._n].copy()
        return np.array(self._rows, dtype=float).reshape(-1, PLANT_ROW)

    def report(self):
        return graph.REPORT_PLANT, PLANT_COLUMNS, self.rows

    def done(self) -> dict:
        return {}


class OnboardNode:
    """`tick`: the path messages visible now, then the command from the pose and, every gps_every ticks, a GPS
    fix; changes of failsafe state as faults. `cn`: the compensation flown per tick."""

    name = "onboard"

    def __init__(self, core, opts):
        self.core = core
        self.rejected = core.rejected
        self.outputs = (CMD, GPS_SENT, FAULTS_AIR)
        self._cn: list[tuple] = []

    def tick(self, k: int, inputs: dict) -> list:
        core = self.core
        for msg, t_d_ns in inputs[REF]:  # from the link's receiving end (LinkNode), which checked each
            core.on_ref(msg, k, t_d_ns, True)
        cmd, gps = core.tick(k, inputs[POSE])
        out = [(CMD, cmd)]
        if gps is not None:
            out.append((GPS_SENT, gps))
        if core.faults:
            out += [(FAULTS_AIR, f) for f in core.take_faults()]
        self._cn.append(core.cn)
        return out

    @property
    def cn(self) -> np.ndarray:
        """The compensation flown per tick so far (m, x and y)."""
        return np.array(self._cn, dtype=float).reshape(-1, 2)

    def report(self):
        return graph.REPORT_ONBOARD, ONBOARD_COLUMNS, self.cn

    def done(self) -> dict:
        return {"refs_used": self.core.refs_used, "stale_refs": self.core.stale}


class GroundNode:
    """`sample`: the fixes visible now, then the path message (path sample + compensation) for t_k; rct-da's link
    estimate when one is due; the up link's faults. Any services.parts.Ground."""

    name = "ground"

    def __init__(self, core, opts):
        self.core = core
        self.rejected = core.rejected
        self.outputs = (REF_SENT, FAULTS_GROUND) + ((DELAY,) if core.delay_estimates else ())

    def sample(self, k: int, inputs: dict) -> list:
        core = self.core
        for msg, t_d_ns in inputs[GPS]:
            core.on_gps(msg, t_d_ns)
        out = [(REF_SENT, core.tick(k))]
        if core.estimate is not None:
            out.append((DELAY, core.estimate))
        if core.faults:
            out += [(FAULTS_GROUND, f) for f in core.take_faults()]
        return out

    def report(self):
        return None

    def done(self) -> dict:
        core = self.core
        extra = {"fixes_used": core.fixes_used, **core.report()}
        if core.rct is not None:
            extra["rct"] = parts.report(core.rct)  # the compensator's own report (services.parts)
        return extra


class LinkNode:
    """The receiving end of one link direction: each message the sender put goes through the link model in the
    order it was sent (`arrive`), and its copies are the reader's VISIBLE input at the tick they become visible
    (`due`). Its outputs are what the mesh records: each delivered copy (at its delivery time), a Lost notice per
    lost message and LinkStats every STATS_EVERY messages (services/link/delivery.py)."""

    def __init__(self, receiver: LinkReceiver, opts):
        self.receiver = receiver
        self.direction = d = receiver.direction
        self.sent, self.delivered = graph.LINKS[d]
        self.lost, self.stats = graph.LOST[d], graph.STATS[d]
        self.lookahead = lookahead_ticks(getattr(opts.link, d), opts.dt)
        self.every = opts.gps_every  # the sender puts one message every gps_every ticks (seq = tick // every)
        self.total = opts.n_samples  # messages the sender puts in the run
        self.due = receiver.deliveries.due_timed  # the reader's VISIBLE input at tick k: [(msg, delivery ns), ...]
        self.sized = receiver.link.config.rate > 0  # a message's size changes its delivery (else it is unused)

    def arrive(self, msg, nbytes: int, now_ns: int | None = None, put_ns: int | None = None) -> list:
        """[(key, message, t_ns), ...]; raises Rejected (counted) for a message the link must not take."""
        rx = self.receiver
        copies = rx.arrive(msg, nbytes, now_ns, put_ns)
        if len(copies) == 1:
            out = [(self.delivered, msg, copies[0])]
        elif copies:
            out = [(self.delivered, msg, t_d_ns) for t_d_ns in copies]
        else:
            out = [(self.lost, rx.lost_notice(msg), msg.stamp_ns)]
        if rx.stats_due():
            out.append(self.final())
        return out

    def final(self) -> tuple:
        """The statistics so far (key, LinkStats, t_ns): every STATS_EVERY messages, and at the end of the run."""
        t_ns = self.receiver.last_stamp_ns
        return self.stats, self.receiver.stats_message(t_ns), t_ns

    def needed(self, k: int) -> int:
        """The highest sender seq that can be visible at tick k (-1: none): none sent less than `lookahead` ticks
        ago can be (lockstep: what the reader awaits before its step at k)."""
        sent_by = k - self.lookahead
        return sent_by // self.every if sent_by >= 0 else -1
