"""One place where random streams are made, so every run is reproducible from its seed."""
import zlib

import numpy as np


def stream_key(name: str) -> int:
    """A stable (not Python-hash-randomised) integer for a stream name."""
    return zlib.crc32(name.encode("utf-8"))


def rng(seed: int, name: str) -> np.random.Generator:
    """Independent generator for stream `name` of run `seed`."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), stream_key(name)]))
