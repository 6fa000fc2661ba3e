"""Flights shared by several test modules: flown once per run of the suite, also under pytest-xdist, where the
first worker to ask flies and the others read its result (pytest-xdist's recipe for a once-only session fixture)."""
import fcntl
import hashlib
import json
import os
import pathlib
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


SUITE_DIR = "ROTORLINK_SUITE_DIR"  # set by tests/helpers/suite.py: one directory for all of make test's sessions
CACHE_SET = "ROTORLINK_CACHE_HERMETIC"  # ROTORLINK_CACHE already points at this suite run's own directory
_own_cache: list[str] = []


def pytest_configure(config):
    """services/diskcache.py's directory: a fresh one per run of the suite (tests/helpers/suite.py makes one for
    all its sessions; else the first session, whose xdist workers inherit it), never the machine's ~/.cache: what
    passes or fails does not depend on what earlier runs left there."""
    if os.environ.get(CACHE_SET):
        return
    import tempfile

    from services import diskcache

    _own_cache.append(tempfile.mkdtemp(prefix="rotorlink-cache-"))
    os.environ[diskcache.ENV], os.environ[CACHE_SET] = _own_cache[0], "1"


def pytest_unconfigure(config):
    import shutil

    for d in _own_cache:
        shutil.rmtree(d, ignore_errors=True)


LONGEST_FIRST = ("test_wall.py", "test_reliability.py", "test_checkpoint.py")  # their 1x flights: 20-40 s each


def pytest_collection_modifyitems(items):
    for item in items:  # the 1x flight they share, flown on one worker while the other works
        if "live_wall_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("live_wall_run"))
    # The workers take the 1x flights in this order: the long ones first, so that the short ones fill in at the end.
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)) if item.get_closest_marker("wall") else 0)


def _once(tmp_path_factory, worker_id, name: str, make):
    """make(dir) -> a picklable result, made once per run of the suite under `name`; a fresh copy for each caller
    (a test that changes what it got changes nothing for the next)."""
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get(SUITE_DIR):
        shared = pathlib.Path(os.environ[SUITE_DIR])
    elif worker_id != "master":  # under xdist: this session's, common to its workers
        shared = shared.parent
    out, result = shared / name, shared / f"{name}.pickle"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not result.exists():
            out.mkdir(exist_ok=True)
            result.write_bytes(pickle.dumps(make(out)))
    return out, pickle.loads(result.read_bytes())


@pytest.fixture(scope="session")
def live_wall_run(tmp_path_factory, worker_id):
    """An 8 s step at 1x with --live (and the logger): one client reads everything, a second subscribes, never
    reads and disconnects mid-flight. Gives (run dir with run.mcap, what the reading client got, summary)."""
    out, result = _once(tmp_path_factory, worker_id, "live-wall", _fly_live_wall)
    return (out, *result)


@pytest.fixture(scope="session")
def reference(tmp_path_factory, worker_id):
    """reference(tree) -> (summary, series): the in-process run of these options, flown once per run of the suite
    (several modules judge the same flight: the paper's circle with RCT is test_rct_system's and test_failsafe's).
    Keyed by every option after build, so that two spellings of the same run are one flight."""
    from services.inprocess import run
    from services.options import build

    def flown(tree: dict):
        opts = build(tree)
        key = hashlib.sha256(json.dumps(opts.to_tree(), sort_keys=True, default=repr).encode()).hexdigest()[:16]
        return _once(tmp_path_factory, worker_id, f"reference-{key}", lambda _: run(opts))[1]

    return flown
