"""The mesh launcher: every service its own process on a Zenoh peer mesh (unix sockets, no router, scouting off).

Starts logger, ground, onboard and plant (in that order; the start-up barrier makes the order harmless),
shows progress (sim time, speed factor, live error) from the plant's status messages, and on completion merges
the plant's and onboard's per-tick records into the same time series and summary as the in-process loop. A
service that dies stops the run: every other process is stopped and the error names the service.
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import threading
import uuid

import numpy as np

from services import graph
from services import messages
from services.clock import wall_seconds
from services.inprocess import make_summary, to_series
from services.mesh import security
from services.mesh.node import Node
from services.mesh.statuses import StatusReader, max_announced
from services.mesh.supervisor import ChildFailed, Supervisor
from services.mesh.topology import unix_mesh
from services.mesh.zconfig import build_config
from services.options import RunOptions


class MeshError(RuntimeError):
    """A run that did not complete; the message names the service and its last error."""


def service_names(logger: bool) -> list[str]:
    """The launch order, from the graph (the recorder first, the pace-maker last)."""
    return [n for n in graph.SERVICES if logger or n != "logger"]


def run_mesh(opts: RunOptions, out: str, quiet: bool = False, run_id: str | None = None, secure: bool = True):
    """`secure`: per-run credentials and access control (services/mesh/security.py); off only for comparisons."""
    os.makedirs(out, exist_ok=True)
    run_id = run_id or f"r{uuid.uuid4().hex[:12]}"
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops the run cleanly even when the launcher was started with SIGINT ignored (a background job
        # of a shell without job control).
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with security.RunDirLock(out):
            return asyncio.run(_run(opts, os.path.abspath(out), run_id, quiet, secure))
    except security.SecurityError as exc:
        raise MeshError(str(exc)) from None
    except KeyboardInterrupt:
        raise MeshError("interrupted (Ctrl-C): every service was stopped") from None


async def _run(opts: RunOptions, out: str, run_id: str, quiet: bool, secure: bool = True):
    options_path = os.path.join(out, "options.json")
    with open(options_path, "w") as f:
        json.dump(opts.to_tree(), f, indent=1)
    names = service_names(opts.logger)
    topo = unix_mesh(out, ["launcher", *names])
    sec = security.RunSecurity(out, run_id, topo, secure)
    sup = Supervisor(out)
    reports: dict[str, dict] = {}
    t0 = wall_seconds()
    try:
        cfg = build_config(listen=topo["launcher"].listen, connect=topo["launcher"].connect,
                           extra=sec.settings("launcher"))
        async with Node(cfg, name="launcher") as node:
            ctl = node.subscribe(messages.key(run_id, graph.ctl("*")))
            common = ["--run", run_id, "--options", options_path, "--out", out, "--expect", ",".join(names)]
            for name in names:
                module, extra = ("services.logger", ["record"]) if name == "logger" else (f"services.{name}", [])
                sup.start(name, module, [*extra, *common, *topo[name].args(), *sec.args()])
            waiting = asyncio.ensure_future(sup.wait())
            progress = Progress(opts, quiet, t0)
            statuses = StatusReader(run_id, names, max_count=max_announced(opts))
            try:
                while not waiting.done():
                    item = await ctl.recv_timeout(0.2)
                    if item is not None:
                        statuses.handle(item.msg, item.key, reports, progress)
                await waiting  # raises ChildFailed
                for item in ctl.drain():
                    statuses.handle(item.msg, item.key, reports, progress)
            except ChildFailed as exc:
                last = reports.get(exc.name, {}).get("error", "")
                raise MeshError(f"{exc}" + (f"\nits last error: {last}" if last else "")) from None
            finally:
                waiting.cancel()
    finally:
        sup.stop_all()
        topo.cleanup()
    wall = wall_seconds() - t0
    series = merge_series(opts, out)
    summary = make_summary(opts, series, wall, "mesh")
    summary["run_id"] = run_id
    loop = reports.get("plant", {}).get("loop_wall_s")
    if loop:  # wall_s counts from the launcher's start; this is the lockstep run alone, like in-process wall_s
        summary["loop_wall_s"] = loop
        summary["loop_speed_factor"] = summary["sim_s"] / loop
    summary["services"] = {**reports, "launcher": {"rejected": statuses.rejected.merge(node.rejected)}}
    summary["link"] = {"up": reports.get("ground", {}).get("link_up"),
                       "down": reports.get("onboard", {}).get("link_down")}
    for name in ("plant.npy", "onboard.npy"):
        os.remove(os.path.join(out, name))
    return summary, series


class Progress:
    """One line per couple of seconds on stderr: simulated time, speed factor, live tracking error."""

    def __init__(self, opts: RunOptions, quiet: bool, t0: float):
        self.opts, self.quiet, self.t0 = opts, quiet, t0
        self._next = t0 + 2.0
        self._path = opts.path

    def update(self, t: float, pos: dict) -> None:
        now = wall_seconds()
        if self.quiet or now < self._next:
            return
        self._next = now + 2.0
        (xd, yd, _), _, _ = self._path.sample(t)
        total = self.opts.run_seconds
        print(f"  t = {t:6.1f} / {total:.0f} s   {t / max(now - self.t0, 1e-9):5.0f}x   "
              f"error x {100 * (xd - pos['x']):6.2f} cm  y {100 * (yd - pos['y']):6.2f} cm", file=sys.stderr)


def merge_series(opts: RunOptions, out: str) -> dict:
    """The per-tick records of the plant and the onboard, in the in-process loop's SERIES layout."""
    return to_series(opts, np.load(os.path.join(out, "plant.npy")), np.load(os.path.join(out, "onboard.npy")))
