"""The onboard's failsafe: how much of the ground's path and compensation to fly, from the down link's arrivals.

`w` is the weight on what the ground sends (its path sample and C_N); 1 - w goes to the onboard's own mission
path on PD alone. The link is judged by the gaps between arrivals, not by the age of what arrives, so a steady
1 s delay is healthy. States:
  awaiting  - nothing received yet (take-off): w = 1 on the start point, as if the ground had sent it;
  linked    - messages keep arriving: w = 1;
  failsafe  - no message for `link_timeout` s: w fades to 0 over `fallback_tau` s;
  rejoining - messages again: w comes back to 1 over `fallback_tau` s, from wherever it was (no step).
The fade is a smoothstep of a phase that moves at 1/fallback_tau per second, so w and its rate are continuous.
Pure core: ticks in, events out.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Event:
    t: float  # s, run time of the change
    source: str  # "down link"
    what: str


class Failsafe:
    def __init__(self, dt: float, link_timeout: float, fallback_tau: float):
        self.dt = dt
        self.timeout_ticks = max(1, round(link_timeout / dt))
        self.step = dt / fallback_tau  # phase per tick
        self.state = "awaiting"
        self.phase = 1.0
        self.w = 1.0
        self._last_arrival: int | None = None
        self._lost_at = 0
        self.events: list[Event] = []

    def arrived(self, k: int) -> None:
        """A new message from the ground became visible at tick k."""
        self._last_arrival = k

    def update(self, k: int) -> float:
        """The weight on the ground's messages at tick k (exactly 1.0 while linked)."""
        last = self._last_arrival
        t = k * self.dt
        if last is None:
            return self.w
        silent = k - last > self.timeout_ticks
        if self.state in ("awaiting", "linked", "rejoining") and silent:
            self.state, self._lost_at = "failsafe", last
            self.events.append(Event(t, "down link", f"silent for {(k - last) * self.dt:.2f} s: failsafe, "
                                                     "flying the mission on PD, compensation fading out"))
        elif self.state == "failsafe" and not silent:
            self.state = "rejoining"
            self.events.append(Event(t, "down link", f"back after {(last - self._lost_at) * self.dt:.2f} s: "
                                                     "compensation ramping in"))
        elif self.state == "awaiting":
            self.state = "linked"
        if self.state == "failsafe":
            self.phase = max(0.0, self.phase - self.step)
        elif self.state == "rejoining":
            self.phase = min(1.0, self.phase + self.step)
            if self.phase >= 1.0:
                self.state = "linked"
                self.events.append(Event(t, "down link", "compensation restored"))
        p = self.phase
        self.w = 1.0 if p >= 1.0 else p * p * (3.0 - 2.0 * p)
        return self.w

    def steady(self, k: int) -> bool:
        """Whether update(k) would give 1.0 and change nothing (linked and not silent, or nothing received yet):
        the onboard's compiled tick may then skip it."""
        last = self._last_arrival
        if last is None:
            return self.w == 1.0
        return self.state == "linked" and k - last <= self.timeout_ticks

    def take_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out
