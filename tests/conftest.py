"""Flights shared by several test modules: flown once per run of the suite, also under pytest-xdist, where the
first worker to ask flies and the others read its result (pytest-xdist's recipe for a once-only session fixture)."""
import fcntl
import json
import pickle
import threading

import pytest

from services.mesh.topology import free_tcp_ports
from tests.helpers.fox_client import collect_sync
from tests.helpers.launch import launch


def _fly_live_wall(out):
    port = free_tcp_ports(1)[0]
    proc = launch(out, "step", "--clock", "wall", "--duration", "8", "--live", f"127.0.0.1:{port}")
    url = f"ws://127.0.0.1:{port}"
    stalled = threading.Thread(target=collect_sync, args=(url, 5.0), kwargs={"read": False}, daemon=True)
    try:
        got = collect_sync(url, 40.0, on_connect=stalled.start)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    with open(out / "summary.json") as f:
        return got, json.load(f)


@pytest.fixture(scope="session")
def live_wall_run(tmp_path_factory, worker_id):
    """An 8 s step at 1x with --live (and the logger): one client reads everything, a second subscribes, never
    reads and disconnects mid-flight. Gives (run dir with run.mcap, what the reading client got, summary)."""
    if worker_id == "master":  # no xdist
        out = tmp_path_factory.mktemp("live-wall")
        return (out, *_fly_live_wall(out))
    shared = tmp_path_factory.getbasetemp().parent  # this session's, common to its workers
    out, result = shared / "live-wall", shared / "live-wall.pickle"
    with open(shared / "live-wall.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not result.exists():
            out.mkdir(exist_ok=True)
            result.write_bytes(pickle.dumps(_fly_live_wall(out)))
    return (out, *pickle.loads(result.read_bytes()))
