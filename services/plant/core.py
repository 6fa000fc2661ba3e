"""The plant service's core: state, disturbance, one control tick at a time."""
from __future__ import annotations

from services import jit
from services.clock import to_ns
from services.messages import Cmd, Pose
from services.state import State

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
        self._stepper = None

    def pose(self) -> Pose:
        msg = Pose(*self.state, stamp_ns=to_ns(self.k * self.dt), seq=self._seq)
        self._seq += 1
        return msg

    def hold_command(self) -> Cmd:
        """Trim controls: what the plant flies before any command has arrived (wall clock only)."""
        lat, lon, col, ped = self.trim_controls
        return Cmd(stamp_ns=0, seq=0, lat=lat, lon=lon, col=col, ped=ped)

    def compile(self) -> None:
        """Fly on the compiled step (services/plant/kernel.py): the same results, several times faster."""
        from .kernel import Stepper

        self._stepper = st = Stepper(self.heli, self.state)
        self._uses_state = getattr(self.disturbance, "uses_state", True)  # else no State is built per step
        form = getattr(self.disturbance, "compiled_form", None)
        form = form() if form is not None else None
        if form is not None:  # the built-in vibration or wind field: the whole tick in one call
            st.fuse(self.heli.limits, form, self._substeps)

    @property
    def records(self) -> bool:
        """Whether `advance` writes the tick's row itself: the whole tick compiled in one call (`compile`)."""
        return self._stepper is not None and self._stepper.tick is not None

    def advance(self, cmd: Cmd, rows=None, i: int = 0, t: float = 0.0) -> None:
        """Fly one control tick with `cmd` held (zero-order hold), plant steps of heli.dt. rows (where `records`):
        an array whose row i gets t, the state before the tick and the command (reports.PLANT_COLUMNS)."""
        st = self._stepper
        if st is None:
            controls = (cmd.lat, cmd.lon, cmd.col, cmd.ped)
            s = self.state
            h = self.heli.dt
            t0 = self.k * self.dt
            for j in range(self._substeps):
                s = self.heli.step(s, controls, self.disturbance.sample(t0 + j * h, s))
            self.state = s
            self.k += 1
            return
        if self.state is not st.last:  # set from outside (a checkpoint): take it
            st.s[:] = self.state
        if st.tick is not None:  # the whole tick in one call
            if rows is None:
                rows, i = st.scratch, 0
            if not st.tick(cmd.lat, cmd.lon, cmd.col, cmd.ped, self.k * self.dt, rows, i, t):
                self.heli.saturate((cmd.lat, cmd.lon, cmd.col, cmd.ped))  # raises, naming the control
        else:
            self._steps_compiled((cmd.lat, cmd.lon, cmd.col, cmd.ped))
        self.state = st.last = State._make(st.s.tolist())
        self.k += 1

    def _steps_compiled(self, controls) -> None:
        """The tick's plant steps on the compiled RK4, the disturbance sampled in Python at each step's start."""
        st = self._stepper
        st.set_controls(self.heli.saturate(controls))
        h = self.heli.dt
        t0 = self.k * self.dt
        sample, rk4, s, c, k = self.disturbance.sample, st.rk4, st.s, st.c, st.k
        for j in range(self._substeps):  # Stepper.step, inlined (two calls fewer per plant step)
            d0, d1, d2 = sample(t0 + j * h, State._make(s.tolist()) if self._uses_state else None)
            rk4(s, c, d0, d1, d2, k, h, s)


class ActuationDelay:
    """The actuation delay, one FIFO for both executors: commands by the tick they were computed for (seq), each
    taking effect `delay` ticks later (trim before the first). In lockstep the command of tick k - delay is always
    there; in wall clock the rule is the newest command computed for a tick <= k - delay that has arrived (a late
    one is replaced by the one before it, held over), and later ones wait for their turn."""

    def __init__(self, delay: int, hold: Cmd):
        self.delay = delay
        self._hold = hold
        self._pending: dict[int, Cmd] = {}
        self.newest: Cmd | None = None

    def add(self, cmd: Cmd) -> None:
        if self.newest is None or cmd.seq > self.newest.seq:
            self._pending[cmd.seq] = cmd

    def take(self, k: int) -> tuple[Cmd, bool]:
        """The command that takes effect at tick k, and whether it is the one computed for tick k - delay."""
        j = k - self.delay
        if j < 0:
            return self._hold, True
        pending = self._pending
        if j in pending and min(pending) == j:  # its own, nothing older waiting (always so in lockstep)
            self.newest = cmd = pending.pop(j)
            return cmd, True
        if pending:
            ready = [s for s in pending if s <= j]
            if ready:
                self.newest = pending[max(ready)]
                for s in ready:
                    del pending[s]
        cmd = self.newest
        if cmd is None:
            return self._hold, False
        return cmd, cmd.seq == j


def make_plant(opts) -> PlantCore:
    """The plant of the run (services.options.RunOptions), with the disturbance part the options name."""
    jit.configure(opts)
    plant = PlantCore(Helicopter(opts.plant, opts.plant_dt), opts.disturbance, opts.seed, opts.dt)
    plant.disturbance = opts.make_part("disturbance")
    if jit.enabled():
        plant.compile()
    return plant
