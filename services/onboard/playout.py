"""The onboard's playout buffer for the delay-aware RCT's preview (packet-based control: Bemporad 1998; playout
after Ramjee et al. 1994).

The ground sends each path sample with C_N ahead of time, stamped with the helicopter-clock time `at_ns` it is
for. The buffer flies, at its own time t, the newest sample with at <= t, advanced along its rates by t - at (so a
late or lost sample costs no time alignment, only extrapolation): the path for at most PATH_HOLD_S (it is smooth
and known to be), C_N for at most HOLD_S; then each holds.
"""
from __future__ import annotations

import bisect


class Playout:
    HOLD_S = 2.0  # C_N: covers the usual loss bursts; beyond, hold the last extrapolated value
    PATH_HOLD_S = 10.0  # the path: through an outage of the down link

    def __init__(self):
        self._at: list[int] = []
        self._msgs: list = []
        self.current = None  # the sample flown at the last fill (its stamp is echoed in the fix)
        self.late = 0  # samples that arrived after their time (the playout delay was too short)

    def add(self, msg, t_rx_ns: int) -> None:
        if self.current is not None and msg.at_ns <= self.current.at_ns:
            return  # older than what is already flying
        if msg.at_ns < t_rx_ns:
            self.late += 1
        i = bisect.bisect_right(self._at, msg.at_ns)
        self._at.insert(i, msg.at_ns)
        self._msgs.insert(i, msg)

    @property
    def idle(self) -> bool:
        """No preview sample has come: `fill` does nothing."""
        return self.current is None and not self._at

    def fill(self, t_ns: int, ref) -> bool:
        """Write the sample for time t_ns into `ref` (a controller Reference); False before the first is due."""
        i = bisect.bisect_right(self._at, t_ns)
        if i:
            self.current = self._msgs[i - 1]
            del self._at[:i], self._msgs[:i]
        m = self.current
        if m is None:
            return False
        age = (t_ns - m.at_ns) * 1e-9
        tau = min(age, self.PATH_HOLD_S)
        ref.x_d, ref.y_d, ref.z_d = m.x_d + m.vx_d * tau, m.y_d + m.vy_d * tau, m.z_d
        tau = min(age, self.HOLD_S)
        ref.vx_d, ref.vy_d = m.vx_d, m.vy_d
        ref.cn_x, ref.cn_y = m.cn_x + m.cn_dot_x * tau, m.cn_y + m.cn_dot_y * tau
        ref.cn_dot_x, ref.cn_dot_y = m.cn_dot_x, m.cn_dot_y
        return True
