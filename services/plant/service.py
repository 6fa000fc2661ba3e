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
The tick loop is the mesh executor (services/mesh/executor.py) driving services.schedule.PlantNode; this module
adds only what the plant does beyond the schedule.
"""
import json

from services import graph
from services.clock import wall_seconds
from services.mesh.executor import Extras, drive
from services.mesh.shell import main_for
from services.plant.core import make_plant
from services.schedule import PlantNode
from services.watchdog import Watchdog

PROGRESS_EVERY_S = 0.5  # wall seconds between progress reports


class PlantExtras(Extras):
    """Progress reports (both clocks); wall clock, the watchdog on the plant's deadline misses and the envelope."""

    def setup(self, shell, node, pubs):
        self.watch = self.fault_pub = None
        if not shell.lockstep:
            self.watch = Watchdog(shell.opts.watchdog, shell.opts.n_ticks, "plant")
            self.fault_pub = shell.publisher(graph.FAULTS_PLANT, required=False)

    def first_tick(self, shell, node):
        self.next_report = wall_seconds()
        return 0

    def after(self, shell, node, k, now, late):
        t = k * shell.opts.dt
        s = node.flown
        watch = self.watch
        if watch is not None:
            (x_d, y_d, _), _, _ = shell.opts.path.sample(t)
            watch.misses(t, shell.deadline_misses, k + 1)
            watch.envelope(t, s.x, s.y, s.phi, s.theta, x_d, y_d)
            if watch.faults:
                shell.put_faults(self.fault_pub, watch.take())
        if wall_seconds() >= self.next_report:
            self.next_report = wall_seconds() + PROGRESS_EVERY_S
            shell.progress(t, json.dumps({"x": s.x, "y": s.y}))

    def done(self, loop_wall_s):
        return {"loop_wall_s": round(loop_wall_s, 4)}


async def body(shell):
    await drive(shell, PlantNode(make_plant(shell.opts), shell.opts), PlantExtras())


def main():
    main_for("plant", __doc__, body)
