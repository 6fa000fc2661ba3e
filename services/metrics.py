"""Tracking-error figures: one definition for summary.json, the MCAP report and the benchmarks."""
from __future__ import annotations

import numpy as np


def tracking_error(desired_xy, true_xy) -> dict:
    """rms and max of |desired - true| per horizontal axis, in cm, over every sample given."""
    e = (np.asarray(desired_xy, dtype=float) - np.asarray(true_xy, dtype=float)) * 100.0
    if e.ndim != 2 or e.shape[1] != 2 or len(e) == 0:
        raise ValueError(f"need an (n, 2) array of positions with n > 0, got shape {e.shape}")
    out = {}
    for i, axis in enumerate("xy"):
        col = e[:, i]
        out[axis] = {"rms": float(np.sqrt(np.mean(col * col))), "max": float(np.max(np.abs(col)))}
    return out
