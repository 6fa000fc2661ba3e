"""Plant service: publishes the true state each tick, flies the command it gets back.

The command computed from pose j takes effect at tick j + actuation_delay (trim before that).
Lockstep (sim clock): pose k, then wait for the command of tick k - delay, then advance; the plant is the
pace-maker. Wall clock: pose at t_k, then the newest command computed for a tick <= k - delay that has arrived by
the tick's deadline (t_k; t_k + dt/2 with no actuation delay); commands for later ticks wait for their turn. A tick
whose own command is not there is a deadline miss: the previous command is held over, and counted. A pose's stamp
is its tick time; its attachment the time it was actually published. At the end the plant sends its per-tick
rows (time, state, applied command) to the launcher. In wall clock its watchdog (services/watchdog.py) judges the
plant's deadline misses (a command missing, or a tick started a whole period late) and the flight envelope; a trip
is a fault on heli/fault.
"""
import json

import numpy as np

from services import graph
from services.clock import to_ns, wall_seconds
from services.plant.core import make_plant
from services.reports import PLANT_COLUMNS, PLANT_ROW
from services.mesh.shell import main_for, recv_valid
from services.messages import Cmd
from services.rejects import Rejected, check_message
from services.watchdog import Watchdog

PROGRESS_EVERY_S = 0.5  # wall seconds between progress reports


class CommandQueue:
    """Wall clock: commands by the tick they were computed for (seq), handed out when due."""

    def __init__(self):
        self._pending: dict[int, object] = {}
        self.newest = None

    def add(self, msg) -> None:
        if self.newest is None or msg.seq > self.newest.seq:
            self._pending[msg.seq] = msg

    def due(self, j: int):
        """The newest command computed for a tick <= j (None if none ever arrived); later ones stay queued."""
        ready = [s for s in self._pending if s <= j]
        if ready:
            self.newest = self._pending[max(ready)]
            for s in ready:
                del self._pending[s]
        return self.newest


async def body(shell):
    opts = shell.opts
    plant = make_plant(opts)
    pose_pub = shell.publisher(graph.POSE)
    cmds = shell.subscribe(graph.CMD)
    await shell.start()
    n, dt = opts.n_ticks, opts.dt
    rows = np.empty((n, PLANT_ROW))
    queue = CommandQueue()
    delay = opts.actuation_delay
    next_report = loop_start = wall_seconds()
    watch = None
    if not shell.lockstep:
        watch = Watchdog(opts.watchdog, n, "plant")
        fault_pub = shell.publisher(graph.FAULTS_PLANT, required=False)
        path = opts.path
    for k in range(n):
        t = k * dt
        late = False
        if not shell.lockstep:
            await shell.clock.sleep_until(t)
            late = shell.clock.now() > t + dt  # this tick started after the next one was due
        pose = plant.pose()
        pose_pub.put(pose, to_ns(t) if shell.lockstep else to_ns(shell.clock.now()))
        j = k - delay  # the command that takes effect now was computed at tick j
        if j < 0:
            cmd = plant.hold_command()
        elif shell.lockstep:
            cmd = (await recv_valid(shell, cmds, f"command for tick {j}", Cmd, j)).msg
        else:
            if delay == 0:
                await shell.clock.sleep_until(t + 0.5 * dt)
            for item in cmds.drain():
                try:
                    check_message(item.msg, Cmd)
                    queue.add(item.msg)
                except Rejected as exc:
                    shell.rejections.reject(item.key, exc)
            cmd = queue.due(j)
            if cmd is None or cmd.seq != j:
                late = True
            cmd = cmd or plant.hold_command()
        s = plant.state
        rows[k] = (t, *s, cmd.lat, cmd.lon, cmd.col, cmd.ped)
        plant.advance(cmd)
        if watch is not None:
            shell.deadline_misses += late
            (x_d, y_d, _), _, _ = path.sample(t)
            watch.misses(t, shell.deadline_misses, k + 1)
            watch.envelope(t, s.x, s.y, s.phi, s.theta, x_d, y_d)
            if watch.faults:
                shell.put_faults(fault_pub, watch.take())
        if wall_seconds() >= next_report:
            next_report = wall_seconds() + PROGRESS_EVERY_S
            shell.progress(t, json.dumps({"x": s.x, "y": s.y}))
    loop_wall = wall_seconds() - loop_start  # the run itself, start-up excluded (the in-process figure's scope)
    await shell.report(graph.REPORT_PLANT, PLANT_COLUMNS, rows)
    shell.done({"loop_wall_s": round(loop_wall, 4)})


def main():
    main_for("plant", __doc__, body)
