"""Wireless-link emulation (pure core, no zenoh)."""
import math


def visible_tick(t_d: float, t_s: float, dt: float) -> int:
    """Index of the first tick at which a message sent at t_s, delivered at t_d, is seen.

    Rule (docs/conventions.md): tick t_j sees it iff t_j >= t_d and t_j > t_s. The small tolerance keeps a delivery
    that lands on a tick boundary (t_s + 1.0 s, say) on that tick despite float rounding.
    """
    eps = 1e-9
    first_after_send = math.floor(t_s / dt + eps) + 1
    first_after_delivery = math.ceil(t_d / dt - eps)
    return max(first_after_send, first_after_delivery)


# Re-exports (imported last: netem imports nothing from here, so there is no cycle).
from .config import LinkConfig, LinkPair  # noqa: E402
from .netem import HIST_EDGES_S, Link  # noqa: E402

__all__ = ["HIST_EDGES_S", "Link", "LinkConfig", "LinkPair", "visible_tick"]
