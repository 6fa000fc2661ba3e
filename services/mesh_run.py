"""The mesh launcher: every service its own process on a Zenoh peer mesh (unix sockets, no router, scouting off).

Starts the services in the graph's order (the start-up barrier makes the order harmless), shows progress (sim
time, speed factor, live error) from the plant's status messages, and on completion builds the same time series and
summary as the in-process loop from what the services report over the mesh (no shared disk: a Series message from
the plant and one from the onboard, faults on their fault keys, counts in their done status).

Which losses end a run (docs/faults.md): the aircraft (plant, onboard) always; any service in sim
clock (lockstep is deterministic only whole). In wall clock a lost ground or logger is a fault: recorded, and the
service respawned (back-off, at most MAX_RESPAWNS times) while the aircraft flies on (its failsafe covers the
gap). A respawned ground restores its checkpoint; a respawned logger writes the next segment, run.<n>.mcap.
"""
from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import sys
import threading
import uuid

from services import graph, messages, processes, reports, watchdog
from services.clock import WallClock, to_ns, wall_seconds
from services.inprocess import fault_list, make_summary, to_series
from services.mesh import placement, security
from services.mesh.node import BLOCK, DROP, Node
from services.mesh.statuses import StatusReader, max_announced
from services.mesh.supervisor import ChildFailed, Supervisor, describe
from services.mesh.topology import unix_mesh
from services.mesh.zconfig import build_config
from services.options import RunOptions
from services.usage import deferred_sigint
from services.viewer import hook as viewer_hook

MAX_RESPAWNS = 3
BACKOFF_S = (0.2, 1.0, 3.0)  # before respawn 1, 2, 3
REPORT_WAIT_S = 3.0  # after the services exit, how long to wait for reports still in flight
POLL_S = 0.01  # the launcher's look at what has arrived
LOGGER_GRACE_S = 3.0  # the logger's drain after every other service is done, before it is told to stop
LOGGER_STOP_S = 10.0  # how long a told logger may take to finish before it is terminated
LOGGER_STOP_EVERY_S = 1.0  # the stop is said again this often until the logger is gone
ACK_INTERVAL_S = 0.05  # the least time between two acks of one service's done report
OUT_OF_LIMITS = "out of limits"  # status of a flight whose watchdog tripped (deadlines, envelope)
log = logging.getLogger("launcher")


class MeshError(RuntimeError):
    """A run that did not complete; the message names the service and its last error. `summary` is what is known
    (status, faults), for summary.json."""

    def __init__(self, message: str, summary: dict | None = None):
        super().__init__(message)
        self.summary = summary or {}


def service_names(logger: bool, mavlink: bool = False) -> list[str]:
    """The launch order, from the graph (the recorder first, the MAVLink gateway next, the pace-maker last)."""
    names = [s for s in graph.SERVICES if logger or s != "logger"]
    return names[:1] + [graph.MAVLINK] + names[1:] if mavlink else names


def run_mesh(opts: RunOptions, out: str, quiet: bool = False, run_id: str | None = None, live: str | None = None,
             secure: bool = True, fork_server=None):
    """Fly `opts` on the mesh; `live` ([HOST:]PORT) also serves the flight to Foxglove (services/viewer).
    `secure`: per-run credentials and access control (services/mesh/security.py); off only for comparisons.
    `fork_server`: one already started (services/launch.py), used if the services are forked, closed in any case."""
    os.makedirs(out, exist_ok=True)
    run_id = run_id or f"r{uuid.uuid4().hex[:12]}"
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops the run cleanly even when the launcher was started with SIGINT ignored (a background job
        # of a shell without job control).
        signal.signal(signal.SIGINT, signal.default_int_handler)
    run = Run(opts, os.path.abspath(out), run_id, quiet, live, secure, fork_server)
    try:
        with security.RunDirLock(out):
            return asyncio.run(run.fly())
    except security.SecurityError as exc:
        raise MeshError(str(exc), run.partial("aborted")) from None
    except KeyboardInterrupt:
        raise MeshError("interrupted (Ctrl-C): every service was stopped", run.partial("interrupted")) from None


class Run:
    """One mesh run's launcher state: reports, faults, respawns."""

    def __init__(self, opts: RunOptions, out: str, run_id: str, quiet: bool, live: str | None = None,
                 secure: bool = True, fork_server=None):
        self.opts, self.out, self.run_id, self.quiet, self.live, self.secure = opts, out, run_id, quiet, live, secure
        self.names = service_names(opts.logger, bool(opts.mavlink.endpoint))
        self.groups = opts.process_groups(self.names)  # composed processes: name -> services (docs/mesh.md)
        self.procs = dict(processes.layout(self.names, self.groups))  # every process, in launch order
        self.process_of = {m: p for p, members in self.procs.items() for m in members}
        self.reports: dict[str, dict] = {}  # done status bodies
        self.series: dict[str, reports.Parts] = {}  # the Series parts each service sent
        self.faults: list[messages.Fault] = []
        self.respawns: dict[str, int] = {}
        self._acked: dict[str, float] = {}  # service -> wall time of its last ack
        self._logger_terminated = False
        self.segments = ["run.mcap"] if opts.logger else []
        self.epoch: float | None = None
        self.clock = WallClock()
        self._fault_pub = None
        self.progress: Progress | None = None  # from the flight's start
        self.fork_server = fork_server  # one started before the run (services/launch.py), or None

    def key(self, suffix: str) -> str:
        return messages.key(self.run_id, suffix)

    async def fly(self):
        opts, out = self.opts, self.out
        options_path = os.path.join(out, "options.json")
        with open(options_path, "w") as f:
            json.dump(opts.to_tree(), f, indent=1)
        topo = unix_mesh(out, ["launcher", *viewer_hook.names(self.live), *self.procs])
        sup = self.sup = Supervisor(out, grace=1.0, spawn=opts.spawn_mode, preload=self._preload(),
                                    server=self.fork_server)
        self.statuses = StatusReader(self.run_id, [*self.names, *viewer_hook.names(self.live)],
                                     max_count=max_announced(opts))
        t0 = self.t0 = wall_seconds()
        try:
            sec = security.RunSecurity(out, self.run_id, topo, self.secure, self.groups)
            if opts.mavlink.endpoint and opts.mavlink.signing:
                from services.mavlink import key as mavlink_key  # pymavlink: only a run that serves MAVLink

                mavlink_key.ensure(out)
            wall = opts.clock == "wall"  # the queued transport, where DROP works (docs/reliability.md)
            cfg = build_config(listen=topo["launcher"].listen, connect=topo["launcher"].connect,
                               extra=sec.settings("launcher"), lowlatency=not wall)
            async with Node(cfg, name="launcher") as node:
                ctl = node.subscribe(self.key(graph.ctl("*")))
                inputs = [node.subscribe(self.key(s)) for s in graph.read_by("launcher")]
                self._node = node
                self._fault_pub = node.publisher(self.key(graph.FAULTS_RUN),
                                                 congestion_control=DROP if wall else BLOCK)
                self._common = ["--run", self.run_id, "--options", options_path, "--out", out,
                                "--expect", ",".join(self.names)]
                self._endpoints = {n: [*topo[n].args(), *sec.args(), *(["--no-lowlatency"] if wall else [])]
                                   for n in topo.services if n != "launcher"}
                self._start_cpus, loop_cpus = self._placement()
                for n, cpus in loop_cpus.items():
                    self._endpoints[n] += ["--cpus", placement.format_set(cpus)]
                progress = self.progress = Progress(opts, self.quiet, t0)

                def start(names):
                    for name in names:
                        if name not in sup.children:
                            sup.start(name, *self._command(name), cpus=self._start_cpus.get(name))

                if self.live:  # the viewer serves before the flight starts, outside it (services/viewer/hook.py)
                    try:
                        await viewer_hook.start(sup, ctl, self.live, self._common, self._endpoints["viewer"],
                                                lambda msg: self._on_status(msg, progress),
                                                meanwhile=lambda: start(p for p in self.procs
                                                                        if p != self.process_of["plant"]))
                    except RuntimeError as exc:
                        raise MeshError(str(exc), self.partial("aborted")) from None
                start(self.procs)
                waiting = asyncio.ensure_future(sup.wait(self._on_failure))
                watchdog = asyncio.ensure_future(self._stop_logger_when_alone())
                try:
                    while not waiting.done():
                        # 10 ms: the reports (other keys) are taken between statuses, and the end of a run waits on
                        # them; a wake-up costs ~20 us, well under 1 % of a core.
                        item = await ctl.recv_timeout(POLL_S)
                        if item is not None:
                            self._on_status(item.msg, progress, item.key)
                        self._take(inputs)
                    await waiting  # raises ChildFailed
                    for item in ctl.drain():
                        self._on_status(item.msg, progress, item.key)
                    await self._await_reports(inputs)
                except ChildFailed as exc:
                    members = self.procs.get(exc.name, (exc.name,))
                    last = "; ".join(e for m in members if (e := self.reports.get(m, {}).get("error", "")))
                    self._fault(exc.name, f"lost ({describe(exc.returncode)}): the flight is stopped")
                    hosted = f" (the process of {', '.join(members)})" if exc.name in self.groups else ""
                    said = str(exc).replace(f"service {exc.name!r}", f"service {exc.name!r}{hosted}", 1)
                    raise MeshError(said + (f"\nits last error: {last}" if last else ""),
                                    self.partial("aborted", failed=exc.name)) from None
                finally:
                    waiting.cancel()
                    watchdog.cancel()
        finally:
            self._fault_pub = None  # the session is closed: later faults are the summary's only
            with deferred_sigint():  # a second Ctrl-C must not leave the sockets behind
                sup.stop_all()
                topo.cleanup()
        return self._summary(wall_seconds() - t0)

    # --- services -------------------------------------------------------------------------------------------
    def _preload(self) -> list[str]:
        """What the fork server imports once: each service's module (what it imports at the top: torch and the
        other lazy imports stay in the service that needs them)."""
        names = [n for n in graph.SERVICES if n in self.names] + (["viewer"] if self.live else [])
        return [f"services.{n}.service" for n in names]  # not mesh.host: runpy warns of a module run preloaded

    def _placement(self):
        """(start-up, loop) CPU sets per service: lockstep only (at 1x the loop idles; the OS places it)."""
        if self.opts.placement == "off" or self.opts.clock != "sim":
            return {}, {}
        torch = self.opts.controller != "pd"  # rct, rct-da, or a plug-in compensator that may use it
        start, loop = placement.plan(self.names, placement.available(), "ground" if torch else None)
        return _per_process(start, self.procs), _per_process(loop, self.procs)

    def _command(self, name: str, rejoin: bool = False) -> tuple[str, list[str]]:
        args = [*self._common, *self._endpoints[name]]
        if name in self.groups:  # each member is given what its own process would be given
            return "services.mesh.host", ["--group", name, "--members", ",".join(self.groups[name]), *args,
                                          "--ack-reports"]
        if name == "logger":
            extra = ["record", "--ack-reports"]
            if rejoin:
                extra += ["--file", self.segments[-1], "--drain-timeout", "1"]
            return "services.logger", [*extra, *args]
        args.append("--ack-reports")
        if name == graph.MAVLINK:
            return "services.mavlink", args
        if name == "ground" and self.opts.mavlink.targets == "mavlink":  # the GCS's targets take its seat
            return "services.mavlink.relay", args
        if rejoin:  # it waits only for the flight, not for the observers (the logger may be down for good)
            flight = [n for n in self.names if n not in graph.OBSERVERS]
            args += ["--rejoin", "--epoch", repr(self.epoch), "--expect", ",".join(flight)]
        return f"services.{name}", args

    async def _on_failure(self, child) -> str:
        """A lost viewer is a fault (the flight goes on without it). In wall clock a lost ground or logger is
        respawned (back-off, limited); anything else fails the run."""
        name = child.name
        if name == viewer_hook.ME:
            self._fault(name, f"lost ({describe(child.proc.returncode)}): no live view for the rest of the run")
            return "dropped"
        if name == self.process_of.get("logger") and self._logger_terminated:
            return "dropped"  # the launcher's own SIGTERM, said as a fault when sent
        members = self.procs.get(name, (name,))
        if self.opts.clock != "wall" or set(members) & set(graph.AIRCRAFT) or self.epoch is None:
            return "fail"
        if name in self.groups:  # one failure domain; its services would have to rejoin together
            self._fault(name, f"lost ({describe(child.proc.returncode)}): a composed process is not respawned; "
                              f"flying on without {', '.join(members)}")
            return "dropped"
        n = self.respawns.get(name, 0)
        children = self.sup.children
        # The flight is over: a respawn could only wait at the barrier for an aircraft that is gone.
        if any(self.process_of[a] in children and children[self.process_of[a]].proc.poll() is not None
               for a in graph.AIRCRAFT):
            self._fault(name, f"lost ({describe(child.proc.returncode)}) after the flight: not respawned")
            return "dropped"
        if n >= MAX_RESPAWNS:
            self._fault(name, f"lost ({describe(child.proc.returncode)}) after {n} respawns: flying on without it")
            return "dropped"
        self.respawns[name] = n + 1
        self._fault(name, f"lost ({describe(child.proc.returncode)}): respawning (attempt {n + 1})")
        await asyncio.sleep(BACKOFF_S[min(n, len(BACKOFF_S) - 1)])
        if name == "logger":
            self.segments.append(f"run.{len(self.segments)}.mcap")
        self.sup.start(name, *self._command(name, rejoin=True), restart=True)
        return "restarted"

    async def _stop_logger_when_alone(self) -> None:
        """Tell the logger to finish when every other service is gone but it waits on (e.g. for a dropped
        ground's done)."""
        if not self.opts.logger:
            return
        while True:
            await asyncio.sleep(0.2)
            others = [c for n, c in self.sup.children.items() if n != self.process_of["logger"]]
            if others and all(c.proc.poll() is not None for c in others):
                break
        await asyncio.sleep(LOGGER_GRACE_S)
        # Said again and again: on a flooded mesh one status can be lost. A logger that still has not finished
        # is terminated (it closes its file on SIGTERM): an observer never holds the run's end.
        logger = self.sup.children[self.process_of["logger"]]
        deadline = wall_seconds() + LOGGER_STOP_S
        while logger.proc.poll() is None and wall_seconds() < deadline:
            self._node.status(self.run_id, "launcher", "stop")
            await asyncio.sleep(LOGGER_STOP_EVERY_S)
        if logger.proc.poll() is None:
            self._logger_terminated = True
            self._fault("logger", f"still recording {LOGGER_STOP_S:g} s after it was told to stop: terminated")
            self.sup.terminate(self.process_of["logger"])

    # --- what arrives ---------------------------------------------------------------------------------------
    def _on_status(self, msg, progress: "Progress", key: str | None = None) -> None:
        """Reports and progress go through the StatusReader (whatever arrives is parsed or refused, never
        raised); the plant's start time is the wall clock's epoch, needed to respawn a service mid-run."""
        if msg.state == "start" and msg.service == "plant" and self.epoch is None:
            try:
                epoch = float(msg.message)
                if not math.isfinite(epoch):
                    raise ValueError(epoch)
            except (TypeError, ValueError) as exc:
                self.statuses.rejected.add(key or graph.ctl("plant"), "bad start", str(exc))
                return
            self.epoch = epoch
            self.clock.start(epoch)
            return
        if self.statuses.handle(msg, key, self.reports, progress) and msg.service in self.names:
            self._ack(msg.service)  # it may close now

    def _ack(self, service: str) -> None:
        """Confirm a service's done report; at most once per ACK_INTERVAL_S, so that a flood of forged reports on an
        open mesh is not answered with a flood of acks (the service repeats nothing: it waits REPORT_ACK_S)."""
        now = wall_seconds()
        if now - self._acked.get(service, float("-inf")) >= ACK_INTERVAL_S:
            self._acked[service] = now
            self._node.status(self.run_id, "launcher", "received", service)

    def _take(self, inputs) -> None:
        for sub in inputs:
            for item in sub.drain():
                msg = item.msg
                if isinstance(msg, messages.Fault):
                    self.faults.append(msg)
                    if msg.what.startswith(watchdog.PREFIX):
                        self._say(msg)
                elif isinstance(msg, messages.Series) and item.key == self.key(graph.report(msg.service)):
                    parts = self.series.setdefault(msg.service, reports.Parts())
                    if not parts.add(msg):
                        self.statuses.rejected.add(item.key, "bad series part", f"rows {msg.first_row}+{msg.rows}")
                    elif parts.complete:
                        self._node.status(self.run_id, "launcher", "received", msg.service)

    async def _await_reports(self, inputs) -> None:
        deadline = wall_seconds() + REPORT_WAIT_S
        while wall_seconds() < deadline:
            self._take(inputs)
            if all(s in self.series and self.series[s].complete for s in ("plant", "onboard")):
                return
            await asyncio.sleep(POLL_S)

    def _fault(self, source: str, what: str, t: float | None = None, say: bool = True) -> None:
        """A fault of the run at `t` (default now): kept, said, and put on the launcher's fault key."""
        f = messages.Fault(stamp_ns=max(0, to_ns(self._now() if t is None else t)), seq=len(self.faults),
                           source=source, what=what)
        self.faults.append(f)
        if say:
            self._say(f)
        if self._fault_pub is not None:
            self._fault_pub.put(f, f.stamp_ns)

    def _say(self, f: messages.Fault) -> None:
        if not self.quiet:
            print(f"  fault at t = {f.stamp_ns * 1e-9:.2f} s: {f.source}: {f.what}", file=sys.stderr)

    def _now(self) -> float:
        """The run's time: the wall clock's from its epoch; in sim clock the plant's last reported (0 before)."""
        if self.epoch is not None:
            return self.clock.now()
        return self.progress.t if self.progress is not None else 0.0

    def _problems(self) -> dict:
        """A logger whose recording stopped early (a full disk): a fault at that time, and a problem of the run."""
        report = self.reports.get("logger", {})
        stopped = report.get("stopped")
        if not (isinstance(stopped, dict) and isinstance(stopped.get("t"), (int, float))
                and math.isfinite(stopped["t"]) and isinstance(stopped.get("why"), str)):
            return {}
        t, why = stopped["t"], stopped["why"]
        self._fault("logger", f"recording stopped: {why}", t, say=False)  # the launcher says "disk full" itself
        name = os.path.basename(str(report.get("file", "run.mcap")))
        return {"problems": [f"{name}: recording stopped at t = {t:.2f} s ({why})"], "disk_full": why == "disk full"}

    # --- the result -----------------------------------------------------------------------------------------
    def _summary(self, wall: float):
        opts = self.opts
        try:
            rows, cn = reports.arrays(self.series, opts.n_ticks)
        except ValueError as exc:
            raise MeshError(f"{exc} arrived over the mesh", self.partial("incomplete")) from None
        series = to_series(opts, rows, cn)
        summary = make_summary(opts, series, wall, "mesh")
        summary["run_id"] = self.run_id
        loop = self.reports.get("plant", {}).get("loop_wall_s")
        if loop:  # wall_s counts from the launcher's start; this is the lockstep run alone, like in-process wall_s
            summary["loop_wall_s"] = loop
            summary["loop_speed_factor"] = summary["sim_s"] / loop
        summary["services"] = {**self.reports, "launcher": {"rejected": self.statuses.rejected.merge(
            self._node.rejected)}}
        summary["link"] = {"up": self.reports.get("ground", {}).get("link_up"),
                           "down": self.reports.get("onboard", {}).get("link_down")}
        summary.update(self._problems())
        self._logger_losses()
        summary.update(self._fault_part())
        summary["timeline"] = self._timeline()
        summary["spawn"] = {m: c.spawn for n, c in self.sup.children.items()  # fork or exec, per service
                            for m in self.procs.get(n, (n,))}
        summary["processes"] = {p: list(members) for p, members in self.procs.items()}  # how they were grouped
        trips = watchdog.tripped(self.faults)
        if trips:  # the aircraft flew, but not as it must: not "completed" (docs/reliability.md)
            summary["status"] = OUT_OF_LIMITS
            summary["watchdog"] = trips
        else:
            summary["status"] = "completed" if not self.dropped else "completed, service lost"
        return summary, series

    def _logger_losses(self) -> None:
        """A segment the logger could not record whole is a fault that says what it lacks."""
        report = self.reports.get("logger", {})
        lost = report.get("lost")
        if isinstance(lost, dict) and lost:
            n = sum(v for v in lost.values() if isinstance(v, int))
            name = os.path.basename(str(report.get("file", self.segments[-1] if self.segments else "")))
            self._fault("logger", f"segment {name} incomplete: lost {n} messages (it fell behind)")

    def _timeline(self) -> dict:
        """Per service, when each phase began (wall s from the launcher's start): spawned, main (imports done),
        session, built (cores made), ready (barrier passed), loop_end, done, exited. Where start-up goes."""
        out = {}
        for proc, child in self.sup.children.items():
            for name in self.procs.get(proc, (proc,)):
                phases = self.reports.get(name, {}).get("phases")
                marks = {"spawned": child.started, **(phases if isinstance(phases, dict) else {}),
                         "exited": child.exited}
                out[name] = {k: round(v - self.t0, 4) for k, v in marks.items() if isinstance(v, (int, float))}
        return out

    @property
    def dropped(self) -> list[str]:
        return [n for n, c in self.sup.children.items() if c.proc.returncode not in (0, None)]

    def _fault_part(self) -> dict:
        part = {"faults": fault_list(self.faults), "respawns": dict(self.respawns)}
        if self.segments:
            part["log_segments"] = list(self.segments)
        return part

    def partial(self, status: str, failed: str | None = None) -> dict:
        """What summary.json says of a run that did not complete."""
        out = {"status": status, "scenario": self.opts.scenario, "controller": self.opts.controller,
               "mode": "mesh", "clock": self.opts.clock, "run_id": self.run_id, "services": self.reports,
               "options": self.opts.to_tree(), **self._fault_part()}
        if failed:
            out["failed"] = failed
        sup = getattr(self, "sup", None)
        if sup is not None:
            out["stopped_by_sigkill"] = list(sup.forced)
        return out


def _per_process(cpus: dict[str, set[int]], procs: dict[str, tuple[str, ...]]) -> dict[str, set[int]]:
    """A composed process runs where any of its services would (the union of their CPU sets)."""
    out = {}
    for p, members in procs.items():
        sets = [cpus[m] for m in members if m in cpus]
        if sets:
            out[p] = set().union(*sets)
    return out


def series_from_log(opts: RunOptions, path: str) -> dict:
    """The run's time series from the Series reports recorded in an MCAP log (services run by hand, no launcher)."""
    from services.logger.reader import iter_records

    prefix = "/report/"
    records = ((topic, messages.decode("series", data)) for topic, _, _, _, data in iter_records(path)
               if prefix in topic)
    try:
        return to_series(opts, *reports.from_records(records, opts.n_ticks))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


class Progress:
    """One line per couple of seconds on stderr: simulated time, speed factor, live tracking error."""

    def __init__(self, opts: RunOptions, quiet: bool, t0: float):
        self.opts, self.quiet, self.t0 = opts, quiet, t0
        self._next = t0 + 2.0
        self._path = opts.path
        self.t = 0.0  # the plant's time last reported

    def update(self, t: float, pos: dict) -> None:
        self.t = t
        now = wall_seconds()
        if self.quiet or now < self._next:
            return
        self._next = now + 2.0
        (xd, yd, _), _, _ = self._path.sample(t)
        total = self.opts.run_seconds
        print(f"  t = {t:6.1f} / {total:.0f} s   {t / max(now - self.t0, 1e-9):5.0f}x   "
              f"error x {100 * (xd - pos['x']):6.2f} cm  y {100 * (yd - pos['y']):6.2f} cm", file=sys.stderr)
