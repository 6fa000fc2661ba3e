"""Time as a dependency: services ask a Clock, never the wall clock directly.

SimClock is virtual time advanced by the lockstep driver; WallClock is real time at 1x measured from the run's
start. Both report seconds since the start of the run; on the wire times are integer nanoseconds.
"""
import asyncio
import time


def to_ns(t: float) -> int:
    return int(round(t * 1e9))


def from_ns(ns: int) -> float:
    return ns * 1e-9


class SimClock:
    """Virtual time; `advance_to` is called by whoever owns the lockstep schedule."""

    kind = "sim"

    def __init__(self, t0: float = 0.0):
        self._t = t0

    def now(self) -> float:
        return self._t

    def advance_to(self, t: float) -> None:
        if t < self._t:
            raise ValueError(f"sim clock cannot go back from {self._t} to {t}")
        self._t = t

    async def sleep_until(self, t: float) -> None:
        # In lockstep nobody waits for time: the schedule moves it.
        self.advance_to(max(t, self._t))


class WallClock:
    """Real time at 1x since the run's epoch; the only place the project reads the wall clock.

    The epoch is a shared instant in Unix time (so services on several hosts with synchronised clocks agree);
    time is then measured on the monotonic clock, which never jumps."""

    kind = "wall"

    def __init__(self):
        self._t0 = time.monotonic()

    def start(self, epoch: float | None = None) -> None:
        """t = 0 at Unix time `epoch` (default: now)."""
        self._t0 = time.monotonic() if epoch is None else time.monotonic() - (time.time() - epoch)

    def now(self) -> float:
        return time.monotonic() - self._t0

    async def sleep_until(self, t: float) -> None:
        """Sleep on the event loop until SPIN_S before t, then spin: the loop's timers are only good to about a
        millisecond, and the control loop's period jitter target is below that."""
        delay = t - self.now()
        if delay > self.SPIN_S:
            await asyncio.sleep(delay - self.SPIN_S)
        while self.now() < t:
            pass

    SPIN_S = 0.004


def epoch_in(seconds: float) -> float:
    """A Unix time `seconds` from now: the epoch the plant announces for a wall-clock run."""
    return time.time() + seconds


def wall_seconds() -> float:
    """Monotonic wall time for measuring how long a run took (not for the run's own clock)."""
    return time.perf_counter()


def wall_stamp() -> str:
    """Local date-time for naming run directories (never used as the run's clock)."""
    return time.strftime("%Y%m%d-%H%M%S")
