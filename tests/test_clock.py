"""The wall clock's sleep (services/clock.py): never early, concurrent sleepers, no leak."""
import asyncio
import os

import pytest

from services import clock as clock_module
from services.clock import WallClock

pytestmark = pytest.mark.pure


def _ticks(clock: WallClock, period: float, n: int) -> list[float]:
    async def run():
        clock.start()
        woke = []
        for k in range(1, n + 1):
            await clock.sleep_until(k * period)
            woke.append(clock.now() - k * period)
        return woke
    return asyncio.run(run())


@pytest.mark.parametrize("timerfd", [True, False])
def test_a_sleep_never_ends_before_its_time(monkeypatch, timerfd):
    if timerfd and not clock_module.timerfd_available():
        pytest.skip("no timerfd on this platform")
    if not timerfd:
        monkeypatch.setattr(clock_module, "timerfd_available", lambda: False)
    late = _ticks(WallClock(), 0.004, 40)
    assert min(late) >= 0.0


def test_sleepers_wake_each_at_its_own_time_and_a_cancelled_one_leaves_no_timer():
    clock = WallClock()

    async def run():
        clock.start()
        order = []

        async def sleeper(name, t):
            await clock.sleep_until(t)
            order.append((name, clock.now() >= t))

        fds = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None
        doomed = asyncio.ensure_future(clock.sleep_until(10.0))
        await asyncio.gather(sleeper("late", 0.03), sleeper("early", 0.01))
        doomed.cancel()
        with pytest.raises(asyncio.CancelledError):
            await doomed
        if fds is not None:
            assert len(os.listdir("/proc/self/fd")) == fds
        return order

    assert asyncio.run(run()) == [("early", True), ("late", True)]
