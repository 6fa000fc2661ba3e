"""The ground's checkpoint: the compensator's state in the run dir, so a respawned ground resumes at once.

torch.save of the network's weights, its counters and the compensation last sent, written to a temporary file
and renamed (a kill mid-write leaves the previous checkpoint whole).
"""
from __future__ import annotations

import logging
import os

CHECKPOINT_S = 2.0  # run seconds between checkpoints (wall clock)
FILE = "ground.ckpt"
log = logging.getLogger("ground")


def supported(ground) -> bool:
    """The paper's RCT is checkpointed; rct-da (its loop model and buffers) is not yet: a respawned one starts new."""
    return ground.rct is not None and hasattr(ground.rct, "state_dict")


def save(out: str, ground) -> None:
    import torch

    rct = ground.rct
    state = {"weights": rct.state_dict(), "calls": rct.calls, "updates": rct.updates,
             "cn": ground.cn, "cn_dot": ground.cn_dot, "fixes_used": ground.fixes_used}
    path = os.path.join(out, FILE)
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)


def restore(out: str, ground) -> bool:
    """Load the checkpoint into `ground` if there is a readable one; False otherwise (a new network flies)."""
    path = os.path.join(out, FILE)
    if not supported(ground) or not os.path.exists(path):
        return False
    import torch

    try:
        state = torch.load(path, weights_only=True)
        ground.rct.load_state_dict(state["weights"])
        ground.rct.calls, ground.rct.updates = int(state["calls"]), int(state["updates"])
        ground.cn, ground.cn_dot = tuple(state["cn"]), tuple(state["cn_dot"])
        ground.fixes_used = int(state["fixes_used"])
    except Exception as exc:  # a damaged checkpoint must not keep the ground down
        log.warning("checkpoint %s unreadable (%s): starting with a new network", path, exc)
        return False
    return True
