"""Sustained MCAP recorder rate with zstd: ~200 000 messages over 6 keys (payloads pre-encoded, as received
from the mesh). Prints msg/s and bytes/msg; no asserts."""
from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from services import messages as m  # noqa: E402
from services.logger.recorder import Recorder  # noqa: E402

N = 200_000
DT_NS = 20_000_000


def payloads(n: int) -> list[tuple[str, bytes, int]]:
    """(key, bytes, stamp_ns): the six per-tick keys in turn, plausible values rounded like a sim would not."""
    rng = np.random.default_rng(0)
    keys = [m.key("bench", s) for s in ("heli/pose", "heli/cmd", "air/gps", "ground/gps", "ground/ref", "air/ref")]
    out = []
    for i in range(n):
        k, tick = i % 6, i // 6
        t = tick * DT_NS
        v = rng.normal(size=12).round(4).tolist()
        if k == 0:
            msg = m.Pose(stamp_ns=t, seq=tick, x=v[0], y=v[1], z=v[2], u=v[3], v=v[4], w=v[5], phi=v[6],
                         theta=v[7], psi=v[8], p=v[9], q=v[10], r=v[11])
        elif k == 1:
            msg = m.Cmd(stamp_ns=t, seq=tick, lat=v[0], lon=v[1], col=v[2], ped=v[3])
        elif k in (2, 3):
            msg = m.Gps(stamp_ns=t, seq=tick, x=v[0], y=v[1], z=v[2], vx=v[3], vy=v[4], vz=v[5])
        else:
            msg = m.Ref(stamp_ns=t, seq=tick, x_d=v[0], y_d=v[1], z_d=v[2], vx_d=v[3], vy_d=v[4], cn_x=v[5],
                        cn_y=v[6])
        out.append((keys[k], m.encode(msg), t + k))
    return out


def run(items, path: str) -> tuple[float, int]:
    t0 = time.perf_counter()
    rec = Recorder(path, {"run": {"bench": "1"}})
    record, flush = rec.record, rec.flush_if_due
    for i, (key, data, t) in enumerate(items):
        record(key, data, t, t, i)
        if not i & 255:
            flush(time.monotonic())
    rec.close()
    return time.perf_counter() - t0, sum(rec.counts.values())


def main() -> None:
    items = payloads(N)
    size = sum(len(d) for _, d, _ in items) / N
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        print(f"{N} messages over 6 keys, mean payload {size:.0f} B, zstd chunks of 1 MiB, flush every 1 s")
        elapsed, written = run(items, path)
        print(f"with derived foxglove pose channel: {N / elapsed:,.0f} input msg/s "
              f"({written} records written, {elapsed:.2f} s), {os.path.getsize(path) / N:.1f} bytes/input msg")
        no_pose = [(k.replace("heli/pose", "heli/pose_raw"), d, t) for k, d, t in items]
        elapsed, written = run(no_pose, path)
        print(f"raw channels only:                  {N / elapsed:,.0f} msg/s "
              f"({elapsed:.2f} s), {os.path.getsize(path) / N:.1f} bytes/msg")


if __name__ == "__main__":
    main()
