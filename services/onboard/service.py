"""Onboard service: the helicopter's computer. Per pose: the freshest path received over the down link, the
failsafe, the LQR-PD command (to the plant), and every gps_every ticks a GPS fix (up the link to the ground).

The down link is emulated here, at its receiving end (services/mesh/linkend.py). Lockstep: before tick k it waits
for every path message that could be visible at tick k, i.e. those sent `lookahead` ticks earlier or more. Wall
clock: it acts on each pose as it comes; a pose handled after its command was due at the plant is a deadline miss.
Changes of failsafe state go out on air/fault, and so does its watchdog's trip (wall clock: its deadline misses
over the run's budget, services/watchdog.py); at the end the compensation applied per tick goes to the launcher.
The tick loop is the mesh executor (services/mesh/executor.py) driving services.schedule.OnboardNode; this module
adds only what the onboard does beyond the schedule.
"""
from services import graph
from services.mesh.executor import Extras, drive
from services.mesh.shell import main_for
from services.onboard.core import make_onboard
from services.schedule import OnboardNode
from services.watchdog import Watchdog


class OnboardExtras(Extras):
    """Wall clock: the watchdog on the onboard's deadline misses."""

    def setup(self, shell, node, pubs):
        self.watch = None if shell.lockstep else Watchdog(shell.opts.watchdog, shell.opts.n_ticks, "onboard")
        self.fault_pub = pubs[graph.FAULTS_AIR]

    def after(self, shell, node, k, now, late):
        if late:
            self.watch.misses(now, shell.deadline_misses, k + 1)
            if self.watch.faults:
                shell.put_faults(self.fault_pub, self.watch.take())


async def body(shell):
    await drive(shell, OnboardNode(make_onboard(shell.opts), shell.opts), OnboardExtras())


def main():
    main_for("onboard", __doc__, body)
