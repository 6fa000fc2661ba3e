"""Flights shared by several test modules (session scope: flown once per run of the suite)."""
import json
import threading

import pytest

from services.mesh.topology import free_tcp_ports
from tests.helpers.fox_client import collect_sync
from tests.helpers.launch import launch


@pytest.fixture(scope="session")
def live_wall_run(tmp_path_factory):
    """An 8 s step at 1x with --live (and the logger): one client reads everything, a second subscribes, never
    reads and disconnects mid-flight. Gives (run dir with run.mcap, what the reading client got, summary)."""
    out = tmp_path_factory.mktemp("live-wall")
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
        summary = json.load(f)
    return out, got, summary
