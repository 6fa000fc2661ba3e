"""Results of costly pure computations on arrays, kept on disk between processes.

The onboard's LQR gain needs scipy, and scipy's import costs every onboard a third of a second or more of CPU at
start-up, on every run and every test, for the same few option sets. So the gain is computed once per set of
inputs and read back from a file after that (docs/performance.md, start-up). A result is stored with np.save,
which keeps every bit; the key is a hash of the computation's name, its inputs' exact bytes and the versions
that could change its result. A missing, unreadable or corrupt file is computed again; a cache that cannot be
written is skipped.

Where: $ROTORLINK_CACHE, else $XDG_CACHE_HOME/rotorlink, else ~/.cache/rotorlink. Delete it at any time.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import tempfile

import numpy as np

ENV = "ROTORLINK_CACHE"


def directory() -> str:
    if os.environ.get(ENV):
        return os.environ[ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "rotorlink")


def key(name: str, *parts) -> str:
    """A hash of `name` and `parts`: arrays by dtype, shape and bytes, bytes as they are, anything else by repr."""
    h = hashlib.sha256(name.encode())
    for p in parts:
        if isinstance(p, bytes):
            h.update(b"|%d|" % len(p))
            h.update(p)
        elif isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f"|{a.dtype.str}{a.shape}|".encode())
            h.update(a.tobytes())
        else:
            h.update(f"|{p!r}|".encode())
    return h.hexdigest()[:32]


def _versions() -> tuple:
    """scipy's and numpy's version files, found without importing scipy."""
    return tuple(os.path.join(os.path.dirname(importlib.util.find_spec(m).origin), "version.py")
                 for m in ("scipy", "numpy"))


def _read(paths) -> list[bytes]:
    out = []
    for path in paths:
        with open(path, "rb") as f:
            out.append(f.read())
    return out


def array(name: str, compute, inputs: tuple, code: tuple = ()) -> np.ndarray:
    """compute() -> one float array, read from the cache when the same `inputs` computed it before. The key also
    holds the source files in `code` (the caller's, which compute) and the scipy and numpy releases."""
    path = os.path.join(directory(), f"{name}-{key(name, *inputs, *_read(code + _versions()))}.npy")
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        pass
    out = np.ascontiguousarray(compute())
    tmp = None
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.save(f, out, allow_pickle=False)
        os.replace(tmp, path)  # whole or not at all, also with two processes writing the same key
    except OSError:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return out
