"""The ground's checkpoint: the compensator's state in the run dir, so a respawned ground resumes at once.

torch.save of the network's weights, its counters and the compensation last sent (ilc: its learnt maps and the
delay estimate), tagged with VERSION and the
run's id, written to a temporary file and renamed (a kill mid-write leaves the previous checkpoint whole). A file
is checked before use (version, run, the network's shapes, finite values); a bad one is rejected, named in the
ground's fault, and the ground starts with a new network. A save that fails (disk full, a directory in its place)
is a fault, never a crash. See docs/errors.md.
"""
from __future__ import annotations

import io
import math
import os

CHECKPOINT_S = 2.0  # run seconds between checkpoints (wall clock)
FILE = "ground.ckpt"
VERSION = 1  # of the layout below; another version's file is rejected
COUNTERS = ("calls", "updates", "fixes_used")


class Rejected(ValueError):
    """A checkpoint that must not be flown; the message says why."""


def supported(ground) -> bool:
    """The paper's RCT is checkpointed, and ilc's learnt maps; rct-da (its loop model and buffers) is not yet: a
    respawned one starts new."""
    return ground.rct is not None and (hasattr(ground.rct, "state_dict") or _maps(ground))


def _maps(ground) -> bool:
    return hasattr(ground.rct, "map_state")  # ilc (services/ground/ilc.py)


def state_of(ground, run: str) -> dict:
    rct = ground.rct
    if _maps(ground):
        return {"version": VERSION, "run": run, "ilc": rct.map_state(), "fixes_used": ground.fixes_used,
                "delay": ground.estimator.state()}
    return {"version": VERSION, "run": run, "weights": rct.state_dict(), "calls": rct.calls,
            "updates": rct.updates, "cn": ground.cn, "cn_dot": ground.cn_dot, "fixes_used": ground.fixes_used}


def save(out: str, ground, run: str) -> None:
    """Write the checkpoint; OSError if it cannot be (torch's own writer would hide the reason)."""
    import torch

    buf = io.BytesIO()
    torch.save(state_of(ground, run), buf)
    path = os.path.join(out, FILE)
    tmp = path + ".tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(buf.getbuffer())
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def check(state, ground, run: str) -> None:
    """Raise Rejected unless `state` is this run's, of this VERSION, shaped as `ground`'s network, all finite."""
    import torch

    if not isinstance(state, dict):
        raise Rejected(f"not a checkpoint ({type(state).__name__})")
    if state.get("version") != VERSION:
        raise Rejected(f"version {state.get('version')!r}, expected {VERSION}")
    if state.get("run") != run:
        raise Rejected(f"from run {state.get('run')!r}, not this one ({run!r})")
    if _maps(ground):
        _counter(state, "fixes_used")
        return
    weights, own = state.get("weights"), ground.rct.state_dict()
    if not isinstance(weights, dict) or set(weights) != set(own):
        raise Rejected(f"weights {sorted(weights) if isinstance(weights, dict) else weights!r}, expected "
                       f"{sorted(own)}")
    for name, w in weights.items():
        if not isinstance(w, torch.Tensor) or w.shape != own[name].shape:
            raise Rejected(f"weights {name!r}: shape {getattr(w, 'shape', w)!r}, expected {tuple(own[name].shape)}")
        if not torch.isfinite(w).all():
            raise Rejected(f"weights {name!r}: not finite")
    for name in ("cn", "cn_dot"):
        v = state.get(name)
        if not (isinstance(v, (tuple, list)) and len(v) == 2 and all(_finite(x) for x in v)):
            raise Rejected(f"{name} = {v!r}: expected two finite numbers")
    for name in COUNTERS:
        _counter(state, name)


def _counter(state: dict, name: str) -> None:
    v = state.get(name)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise Rejected(f"{name} = {v!r}: expected a non-negative integer")


def restore(out: str, ground, run: str) -> str:
    """Load the checkpoint into `ground` when it passes `check`. Returns what happened, for the ground's fault:
    "restored", "none" (no file) or "rejected: <why>" (the ground keeps its new network)."""
    path = os.path.join(out, FILE)
    if not supported(ground) or not os.path.lexists(path):
        return "none"
    import torch

    try:
        try:
            state = torch.load(path, weights_only=True)
        except IsADirectoryError:
            raise Rejected(f"{FILE} is a directory") from None
        except Exception as exc:  # random bytes, a cut file, a hostile pickle: all just unreadable
            raise Rejected(f"unreadable ({type(exc).__name__}: {str(exc)[:120]})") from None
        check(state, ground, run)
        if _maps(ground):
            try:
                ground.estimator.load_state(state["delay"])  # the playout delay right from the first fix
                ground.rct.load_map(state["ilc"])
            except (KeyError, TypeError, ValueError) as exc:
                raise Rejected(str(exc)[:160]) from None
            ground.fixes_used = state["fixes_used"]
            return "restored"
    except Rejected as exc:
        return f"rejected: {exc}"
    ground.rct.load_state_dict(state["weights"])
    ground.rct.calls, ground.rct.updates = state["calls"], state["updates"]
    ground.cn, ground.cn_dot = tuple(float(x) for x in state["cn"]), tuple(float(x) for x in state["cn_dot"])
    ground.fixes_used = state["fixes_used"]
    return "restored"


class Saver:
    """Checkpoints every CHECKPOINT_S; a failure, and the first success after one, come back as a fault text."""

    def __init__(self, out: str, run: str, t0: float):
        self.out, self.run = out, run
        self.next = t0 + CHECKPOINT_S
        self.problem: str | None = None

    def due(self, t: float, ground) -> str | None:
        if t < self.next:
            return None
        self.next = t + CHECKPOINT_S
        try:
            save(self.out, ground, self.run)
        except OSError as exc:
            from services.outputs import describe

            problem = f"checkpoint save failed ({describe(exc)}: {exc.filename or FILE}); a respawn starts new"
            if os.path.isdir(os.path.join(self.out, FILE)):
                problem = f"checkpoint save failed ({FILE} is a directory); a respawn starts new"
            said, self.problem = self.problem, problem
            return problem if problem != said else None
        if self.problem is not None:
            self.problem = None
            return "checkpoint saved again"
        return None


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
