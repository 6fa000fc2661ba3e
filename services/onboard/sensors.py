"""Realistic sensors, `[sensors]`: a GPS with noise, latency and dropouts, an IMU with noise on attitude and rates
(the paper's second item of future work: "GPS signals ... should be stabilized"). All zero by default: the
paper's ideal sensors, the helicopter flies its true state and the ground gets it.

With any of them on, the onboard flies on its state estimate (estimator.py) and sends the GPS fix, noisy and
late as the receiver gives it, to the ground; `age_ns` in the fix says how old its position is when sent (the
latency, plus the time since the last fix through a dropout, when the last one is sent again).
Seeded: services.seeding.rng(seed, "sensors/gps") and (seed, "sensors/imu"), drawn in a fixed order per tick
and per fix, so the in-process loop and the mesh draw the same numbers.

`ground_track = "rtk"`: the ground gets a precise track instead of the receiver's fix (an RTK solution computed
at the ground base from the raw observables the aircraft relays with its fix: the same link and delay, and the
aircraft never has it). The onboard still flies on its own noisy GPS; the fixes sent carry the true position and
velocity at their stamp with the track's own noise (track_std, track_vel_std; stream "sensors/track"), age 0.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from services.plant.model import world_velocity
from services.plant.params import check_limits, check_numbers
from services.seeding import rng
from services.state import state_of


@dataclass(frozen=True)
class SensorConfig:
    """The receivers' errors (all 0: the paper's ideal sensors) and the estimator's one tuning, each unit beside it."""

    gps_std: float = 0.0  # m per axis, the GPS fix's position noise (standard deviation)
    gps_vel_std: float = 0.0  # m/s per axis, the GPS fix's velocity noise
    gps_latency: float = 0.0  # s, rounded to control ticks: how old a fix's position is when the receiver gives it
    gps_dropout: float = 0.0  # % of fixes the receiver misses (0..100)
    att_std: float = 0.0  # rad per Euler angle, the IMU's attitude noise
    rate_std: float = 0.0  # rad/s per rate, the IMU's rate noise
    pos_walk: float = 0.5  # m/s^2 per sqrt(s); how fast the estimator lets the unmodelled acceleration move
    ground_track: str = "gps"  # the fixes the ground gets: "gps" (the receiver's), "rtk" (a precise track of the truth)
    track_std: float = 0.005  # m per axis, the track's position noise (ground_track = "rtk")
    track_vel_std: float = 0.005  # m/s per axis, the track's velocity noise (ground_track = "rtk")

    def __post_init__(self):
        if self.ground_track not in TRACKS:
            raise ValueError(f"ground_track: unknown {self.ground_track!r}; choose one of {', '.join(TRACKS)}")
        check_numbers(self, nonnegative=True, skip=("ground_track",))
        check_limits(self, {"gps_dropout": ("<=", 100, " %"), "gps_latency": ("<=", 2.0, " s"),
                            "pos_walk": (">", 0, "")})
        if self.ground_track != "gps" and self.ideal:
            raise ValueError(f"ground_track: {self.ground_track!r} replaces the GPS fix the ground gets, but the "
                             "sensors are ideal (the ground already gets the true state); set gps_std")

    @property
    def ideal(self) -> bool:
        """The onboard's own sensors are perfect (the ground track is not one of them)."""
        return all(getattr(self, name) == 0 for name in SENSORS)


SENSORS = ("gps_std", "gps_vel_std", "gps_latency", "gps_dropout", "att_std", "rate_std")  # the onboard's own
TRACKS = ("gps", "rtk")  # ground_track: the receiver's fix, or a precise track from the ground's RTK base


class Sensors:
    """What the onboard measures of the true pose: `imu(pose)` every tick, `gps(k, pose)` every fix."""

    def __init__(self, config: SensorConfig, seed: int, dt: float):
        self.config = config
        self.dt = dt
        self.latency_ticks = int(round(config.gps_latency / dt))
        self._gps_rng = rng(seed, "sensors/gps")
        self._imu_rng = rng(seed, "sensors/imu")
        self._track_rng = rng(seed, "sensors/track")
        self._past = deque(maxlen=self.latency_ticks + 1)  # (stamp_ns, position, world velocity) per tick
        self._last = None  # the last fix the receiver gave: (stamp_ns of its time, position, velocity)
        self.dropouts = 0

    def imu(self, pose) -> tuple:
        """Measured (phi, theta, psi, p, q, r)."""
        c = self.config
        n = self._imu_rng.standard_normal(6).tolist()
        a, r = c.att_std, c.rate_std
        return (pose.phi + a * n[0], pose.theta + a * n[1], pose.psi + a * n[2],
                pose.p + r * n[3], pose.q + r * n[4], pose.r + r * n[5])

    def record(self, pose) -> None:
        """Every tick: the truth the receiver will report `latency` later."""
        self._past.append((pose.stamp_ns, (pose.x, pose.y, pose.z), world_velocity(state_of(pose))))

    def gps(self) -> tuple[int, tuple, tuple, bool]:
        """The fix the receiver gives now: (its time ns, position, velocity, fresh). A dropout repeats the
        last fix (fresh False)."""
        c = self.config
        n = self._gps_rng.standard_normal(6).tolist()
        u = float(self._gps_rng.random())
        if self._last is not None and u < c.gps_dropout / 100.0:
            self.dropouts += 1
            return (*self._last, False)
        t_ns, p, v = self._past[0]
        fix = (t_ns, *_noisy(p, v, c.gps_std, c.gps_vel_std, n))
        self._last = fix
        return (*fix, True)

    def track(self) -> tuple[tuple, tuple]:
        """The ground's precise track of this tick (ground_track = "rtk"): true position and velocity plus the
        track's own noise, from a stream of its own (the GPS's draws stay as they were)."""
        n = self._track_rng.standard_normal(6).tolist()
        _, p, v = self._past[-1]
        return _noisy(p, v, self.config.track_std, self.config.track_vel_std, n)


def _noisy(p, v, ps: float, vs: float, n: list) -> tuple[tuple, tuple]:
    """Position p (m) and velocity v (m/s) with noise of std ps and vs per axis from six standard normals n."""
    return ((p[0] + ps * n[0], p[1] + ps * n[1], p[2] + ps * n[2]),
            (v[0] + vs * n[3], v[1] + vs * n[4], v[2] + vs * n[5]))


class Sensing:
    """The onboard's sensing with real sensors: measures, estimates (estimator.py) and reports the fix. Built
    only when some sensor option is non-zero; the ideal sensors need none of this."""

    def __init__(self, config: SensorConfig, seed: int, design, dt: float):
        from .estimator import StateEstimator

        self.sensors = Sensors(config, seed, dt)
        self.estimator = StateEstimator(design, dt, config.gps_std, config.gps_vel_std, config.pos_walk,
                                        self.sensors.latency_ticks)
        trim = (float(design.trim_controls[0]), float(design.trim_controls[1]))
        self._cmds = deque([trim] * (design.delay + 1), maxlen=design.delay + 1)  # oldest acts now
        self._flown = deque(maxlen=self.sensors.latency_ticks + 1)  # (stamp_ns, cn_x, cn_y) per tick
        self.dt = dt

    def state(self, k: int, pose) -> tuple:
        """The 12-state to fly on at tick k."""
        self.sensors.record(pose)
        return self.estimator.tick(k, self.sensors.imu(pose), self._cmds[0])

    def commanded(self, stamp_ns: int, lat: float, lon: float, cn_x: float, cn_y: float) -> None:
        self._cmds.append((lat, lon))
        self._flown.append((stamp_ns, cn_x, cn_y))

    def fix(self, stamp_ns: int):
        """(position, velocity, age_ns, flown C_N at the fix's time) of the fix to send now."""
        t_ns, pos, vel, fresh = self.sensors.gps()
        if fresh:
            self.estimator.gps(int(round(t_ns * 1e-9 / self.dt)), pos, vel)
        if self.sensors.config.ground_track == "rtk":  # the ground learns from its track of now, not the GPS
            pos, vel = self.sensors.track()
            return pos, vel, 0, self._flown[-1][1:]
        cn = next(((cx, cy) for ts, cx, cy in self._flown if ts == t_ns), self._flown[-1][1:])
        return pos, vel, stamp_ns - t_ns, cn
