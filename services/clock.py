"""Time as a dependency: services ask a Clock, never the wall clock directly.

SimClock is virtual time advanced by the lockstep driver; WallClock is real time at 1x measured from the run's
start. Both report seconds since the start of the run; on the wire times are integer nanoseconds.
"""
import asyncio
import ctypes
import os
import sys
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
        """Sleep on the event loop until t. The loop's own timers are only good to about a millisecond (epoll
        waits in whole ms), below the control loop's period jitter target, so a timerfd armed at t wakes it
        instead (Linux; the kernel's timer), TIMERFD_SPIN_S before t, then a short spin for the loop's own wake-up.
        Elsewhere: the loop's timer until SPIN_S before t, then a spin, which costs the CPU its length every tick."""
        target = self._t0 + t
        delay = target - time.monotonic()
        if delay <= 0:
            return
        if timerfd_available():
            if delay > self.TIMERFD_SPIN_S:
                await timerfd_sleep_until(target - self.TIMERFD_SPIN_S)
        elif delay > self.SPIN_S:
            await asyncio.sleep(delay - self.SPIN_S)
        while self.now() < t:
            pass

    SPIN_S = 0.004  # after the loop's timer (ms resolution)
    TIMERFD_SPIN_S = 0.0003  # after a timerfd: its wake-up through the loop takes about 0.15 ms at real-time priority


def epoch_in(seconds: float) -> float:
    """A Unix time `seconds` from now: the epoch the plant announces for a wall-clock run."""
    return time.time() + seconds


def wall_seconds() -> float:
    """Monotonic wall time for measuring how long a run took (not for the run's own clock)."""
    return time.perf_counter()


def wall_stamp() -> str:
    """Local date-time for naming run directories (never used as the run's clock)."""
    return time.strftime("%Y%m%d-%H%M%S")


# --- a sleep to an absolute CLOCK_MONOTONIC time, woken by a Linux timerfd (through ctypes: os.timerfd_* arrive
# only in Python 3.13) ---------------------------------------------------------------------------------------
_CLOCK_MONOTONIC = 1  # the clock of time.monotonic() on Linux
_TFD_NONBLOCK, _TFD_CLOEXEC, _TFD_TIMER_ABSTIME = 0o4000, 0o2000000, 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_libc = None


def timerfd_available() -> bool:
    global _libc
    if _libc is None:
        _libc = False
        if sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL(None, use_errno=True)
                fd = libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
                if fd >= 0:
                    os.close(fd)
                    _libc = libc
            except (OSError, AttributeError):
                pass
    return _libc is not False


async def timerfd_sleep_until(target: float) -> None:
    """Return once time.monotonic() >= target (s). One timerfd per call: several tasks may sleep at once."""
    fd = _libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    if fd < 0:
        raise OSError(ctypes.get_errno(), "timerfd_create")
    loop = asyncio.get_running_loop()
    try:
        sec = int(target)
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(sec, max(1, int((target - sec) * 1e9))))
        if _libc.timerfd_settime(fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime")
        woke = loop.create_future()
        loop.add_reader(fd, lambda: woke.done() or woke.set_result(None))
        try:
            await woke
        finally:
            loop.remove_reader(fd)
    finally:
        os.close(fd)
