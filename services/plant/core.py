"""The plant service's core: state, disturbance, one control tick at a time."""
from __future__ import annotations

from services.clock import to_ns
from services.messages import Cmd, Pose

from .disturbance import Disturbance, DisturbanceConfig
from .model import Helicopter


class PlantCore:
    def __init__(self, heli: Helicopter, dist: DisturbanceConfig, seed: int, dt: float):
        n = round(dt / heli.dt)
        if n < 1 or abs(n * heli.dt - dt) > 1e-12:
            raise ValueError(f"control period {dt} s must be a whole number of plant steps of {heli.dt} s")
        self.heli = heli
        self.dt = dt
        self._substeps = n
        self.disturbance = Disturbance(dist, seed, heli.dt)
        self.state, self.trim_controls = heli.trim()
        self.k = 0
        self._seq = 0

    def pose(self) -> Pose:
        msg = Pose(*self.state, stamp_ns=to_ns(self.k * self.dt), seq=self._seq)
        self._seq += 1
        return msg

    def hold_command(self) -> Cmd:
        """Trim controls: what the plant flies before any command has arrived (wall clock only)."""
        lat, lon, col, ped = self.trim_controls
        return Cmd(stamp_ns=0, seq=0, lat=lat, lon=lon, col=col, ped=ped)

    def advance(self, cmd: Cmd) -> None:
        """Fly one control tick with `cmd` held (zero-order hold), plant steps of heli.dt."""
        controls = (cmd.lat, cmd.lon, cmd.col, cmd.ped)
        s = self.state
        h = self.heli.dt
        t0 = self.k * self.dt
        for i in range(self._substeps):
            s = self.heli.step(s, controls, self.disturbance.sample(t0 + i * h, s))
        self.state = s
        self.k += 1


def make_plant(opts) -> PlantCore:
    """The plant of the run (services.options.RunOptions), with the disturbance part the options name."""
    plant = PlantCore(Helicopter(opts.plant, opts.plant_dt), opts.disturbance, opts.seed, opts.dt)
    plant.disturbance = opts.make_part("disturbance")
    return plant
