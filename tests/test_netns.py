"""The mesh across two hosts: network namespaces joined by a veth pair, services on TCP, started by hand the way
they would be on a helicopter and a ground station. Skipped where network namespaces cannot be made."""
import json
import os
import subprocess
import sys
import uuid

import numpy as np
import pytest

from services.inprocess import run as run_inprocess
from services.logger.reader import iter_records
from services.mesh_run import series_from_log
from services.options import build

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HELI, GROUND = "10.211.0.1", "10.211.0.2"


def sh(*cmd):
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.fixture
def hosts():
    tag = uuid.uuid4().hex[:6]
    heli, ground = f"rl-heli-{tag}", f"rl-gnd-{tag}"
    if os.geteuid() != 0 or sh("ip", "netns", "add", heli).returncode != 0:
        pytest.skip("network namespaces need root and iproute2")
    try:
        steps = [
            ("ip", "netns", "add", ground),
            ("ip", "link", "add", f"v{tag}a", "type", "veth", "peer", "name", f"v{tag}b"),
            ("ip", "link", "set", f"v{tag}a", "netns", heli),
            ("ip", "link", "set", f"v{tag}b", "netns", ground),
            ("ip", "-n", heli, "addr", "add", f"{HELI}/24", "dev", f"v{tag}a"),
            ("ip", "-n", ground, "addr", "add", f"{GROUND}/24", "dev", f"v{tag}b"),
            ("ip", "-n", heli, "link", "set", f"v{tag}a", "up"),
            ("ip", "-n", ground, "link", "set", f"v{tag}b", "up"),
            ("ip", "-n", heli, "link", "set", "lo", "up"),
            ("ip", "-n", ground, "link", "set", "lo", "up"),
        ]
        for step in steps:
            r = sh(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot build the test hosts: {' '.join(step)}: {r.stderr.strip()}")
        yield heli, ground
    finally:
        sh("ip", "netns", "del", heli)
        sh("ip", "netns", "del", ground)


def endpoints(scheme: str):
    """The plant's and the onboard's endpoints on the helicopter, the ground's on the ground station."""
    return f"{scheme}/{HELI}:7447", f"{scheme}/{HELI}:7448", f"{scheme}/{GROUND}:7447"


def two_host_services(heli: str, ground: str, scheme: str) -> dict:
    """name: (host, module and its arguments), the way they would be started by hand on the two machines."""
    plant, onboard, gnd = endpoints(scheme)
    return {
        "plant": (heli, ["services.plant", "--listen", plant]),
        "onboard": (heli, ["services.onboard", "--listen", onboard, "--connect", plant]),
        "ground": (ground, ["services.ground", "--listen", gnd, "--connect", plant, "--connect", onboard]),
        "logger": (ground, ["services.logger", "record", "--connect", plant, "--connect", onboard,
                            "--connect", gnd]),
    }


def fly_by_hand(services: dict, common: list[str]) -> None:
    """Start each service in its namespace and wait for all to end of themselves; each must exit 0."""
    procs = {}
    try:
        for name, (ns, args) in services.items():
            procs[name] = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", *args, *common],
                                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        results = {name: p.communicate(timeout=120) for name, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
    for name, p in procs.items():
        assert p.returncode == 0, (name, results[name][1][-2000:])


def test_services_on_two_hosts_fly_the_in_process_run(hosts, tmp_path):
    heli, ground = hosts
    out = str(tmp_path)
    tree = {"scenario": "circle", "controller": "rct", "duration": 6.0, "mode": "mesh", "out": out,
            "link": {"delay": 0.2, "loss": 5.0}}
    with open(os.path.join(out, "options.json"), "w") as f:
        json.dump(build(tree).to_tree(), f)
    common = ["--run", "twohosts", "--options", os.path.join(out, "options.json"), "--out", out]
    fly_by_hand(two_host_services(heli, ground, "tcp"), common)
    series = series_from_log(build(tree), os.path.join(out, "run.mcap"))  # no shared disk: what the mesh carried
    _, ref = run_inprocess(build({**tree, "mode": "in-process"}))
    assert np.max(np.abs(series["x"] - ref["x"])) <= 1e-9 and np.max(np.abs(series["y"] - ref["y"])) <= 1e-9
    topics = {t.split("/", 2)[2] for t, *_ in iter_records(os.path.join(out, "run.mcap"))}
    assert {"heli/pose", "heli/cmd", "air/gps", "ground/gps", "ground/ref", "air/ref"} <= topics


def test_two_hosts_over_mtls_refuse_and_deny_outsiders(hosts, tmp_path):
    """mTLS between the hosts, one certificate per service; an outsider on the ground host attacks each endpoint
    with no certificate, another CA's certificate, and a real certificate of an identity that owns nothing it
    forges: refused or denied, and the run equals the in-process one."""
    from services import certs

    heli, ground = hosts
    out = str(tmp_path / "run")
    os.makedirs(out)
    tls, other = str(tmp_path / "tls"), str(tmp_path / "other")
    certs.make_all(tls, (HELI, GROUND))
    certs.make_all(other, (HELI, GROUND))
    # 120 s: a few seconds of wall time, so every attack (each refusal takes up to 0.5 s) lands during the flight
    tree = {"scenario": "circle", "controller": "rct", "duration": 120.0, "mode": "mesh", "out": out,
            "link": {"delay": 0.2, "loss": 5.0}}
    with open(os.path.join(out, "options.json"), "w") as f:
        json.dump(build(tree).to_tree(), f)
    plant, onboard, gnd = endpoints("tls")
    common = ["--run", "mtls", "--options", os.path.join(out, "options.json"), "--out", out, "--tls-dir", tls]
    services = two_host_services(heli, ground, "tls")
    attackers = {"plant": (plant, "viewer"), "onboard": (onboard, "plant"), "ground": (gnd, "onboard")}
    outsiders = {}
    try:
        for name, (ep, who) in attackers.items():
            outsiders[name] = subprocess.Popen(
                ["ip", "netns", "exec", ground, sys.executable, "-m", "tests.helpers.outsider", "--run", "mtls",
                 "--endpoint", ep, "--tls-dir", tls, "--other-ca-dir", other, "--as", who],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        fly_by_hand(services, common)
    finally:
        for p in outsiders.values():
            p.kill()
    for name, p in outsiders.items():
        lines = [json.loads(x) for x in p.communicate(timeout=10)[0].splitlines() if x.strip()]
        assert {"no certificate": "refused"} in lines and {"other CA": "refused"} in lines, (name, lines)
        assert any(x.get("alive") for x in lines), (name, lines)
    series = series_from_log(build(tree), os.path.join(out, "run.mcap"))
    _, ref = run_inprocess(build({**tree, "mode": "in-process"}))
    assert np.max(np.abs(series["x"] - ref["x"])) <= 1e-9 and np.max(np.abs(series["y"] - ref["y"])) <= 1e-9
