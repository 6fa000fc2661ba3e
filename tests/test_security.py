"""A secured mesh: an outsider peer attacking a live run through each endpoint is refused (no or wrong credentials)
or denied (real credentials of an identity that does not own the keys it forges), and the run flies bit for bit
as the clean one; the run dir is private, a second launcher on a live run dir stops with one line."""
import json
import os
import stat
import threading
import time

import numpy as np
import pytest

from tests.helpers import outsider
from services import graph
from services.mesh import security
from services import processes
from services.mesh_run import MeshError, run_mesh, service_names
from services.options import build

# 200 s: a few seconds of wall time, so the attacks land while the run is live. PD: what is attacked is the mesh,
# not the compensator, and PD's ground starts without torch.
OPTS = {"scenario": "circle", "controller": "pd", "duration": 200.0, "mode": "mesh",
        "link": {"delay": 0.1, "loss": 2.0}}
# Every process of the run listens: the services' own, or the composed one that hosts several (sim clock's
# default composes, docs/mesh.md), whose identity owns what its services own.
PROCESSES = [p for p, _ in processes.layout(service_names(True), build(OPTS).process_groups(graph.SERVICES))]
LISTENERS = ["launcher", *PROCESSES]


def data_stream(path):
    from services.logger.reader import iter_records

    out = {}
    for topic, log_ns, pub_ns, seq, data in iter_records(path):
        suffix = topic.split("/", 2)[2]
        if not suffix.startswith("ctl/"):
            out.setdefault(suffix, []).append((log_ns, pub_ns, seq, bytes(data)))
    return {k: sorted(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("clean"))
    summary, series = run_mesh(build(OPTS), out, quiet=True, run_id="clean")
    return out, summary, series


AS_WHO = {"launcher": "ground", "logger": "plant" if "plant" in PROCESSES else "viewer", "ground": "logger",
          "onboard": "ground", "plant": "viewer", "aircraft": "ground", "flight": "logger", "station": "viewer"}


def attack_one(out: str, run: str, name: str, found: dict) -> None:
    """The outsider on one endpoint while the run is live: real credentials of an identity that owns none of the
    forged keys (AS_WHO), forging until stopped; meanwhile no credentials and a wrong password, both refused."""
    try:
        ep = outsider.wait_for_endpoints(out, [name])[name]["listen"][0]
        user, password = outsider.credentials(os.path.join(out, security.AUTH_DIR), AS_WHO[name])
        forger = outsider.Forger(outsider.outsider_config(ep, user=user, password=password), run, user)
        found.setdefault("forgers", []).append(forger)
        for label, kw in (("none", {}), ("wrong", {"user": user, "password": "0" * 32})):
            try:
                outsider.Forger(outsider.outsider_config(ep, timeout_ms=500, **kw), run).stop()
                found.setdefault("admitted", []).append((label, name))
            except Exception:
                found.setdefault("refused", []).append((label, name))
        if name == PROCESSES[-1]:  # the pace-maker opened its link to the process before it: claim that one's id
            zid = security.load_credentials(os.path.join(out, security.AUTH_DIR))[PROCESSES[-2]]["zid"]
            try:
                spoof = outsider.Forger(outsider.outsider_config(ep, user=user, password=password, zid=zid,
                                                                 timeout_ms=500), run, user)
                found.setdefault("forgers", []).append(spoof)
            except Exception:
                pass  # refused (that id is already connected): as good as denied
        # The listener was alive through the refused attempts: the forger's link to it still stands.
        found.setdefault("alive", []).append((name, len(forger.session.info.peers_zid()) > 0))
    except Exception as exc:  # reported by the test
        found.setdefault("error", []).append((name, repr(exc)))


def watch(out: str, found: dict) -> None:
    """The viewer's way in: endpoints.json and its own credentials; it may read everything."""
    import zenoh

    from services.mesh.zconfig import build_config

    try:
        outsider.wait_for_endpoints(out, LISTENERS)
        run, connect, extra = security.join_settings(out, "viewer")
        found["viewed"] = 0

        def seen(_sample):
            found["viewed"] += 1

        with zenoh.open(build_config([], connect, extra=extra)) as session:
            session.declare_subscriber(f"rotorlink/{run}/**", seen)
            deadline = time.monotonic() + 30
            while found["viewed"] < 1000 and time.monotonic() < deadline:
                time.sleep(0.02)
    except Exception as exc:
        found.setdefault("error", []).append(("viewer", repr(exc)))


def test_outsider_is_refused_or_denied_and_the_run_is_unchanged(tmp_path, clean):
    clean_out, clean_summary, clean_series = clean
    out, found = str(tmp_path / "atk"), {}
    os.makedirs(out)
    threads = [threading.Thread(target=attack_one, args=(out, "atk", n, found), daemon=True) for n in LISTENERS]
    threads.append(threading.Thread(target=watch, args=(out, found), daemon=True))
    for t in threads:
        t.start()
    try:
        summary, series = run_mesh(build(OPTS), out, quiet=True, run_id="atk")
    finally:
        for t in threads:
            t.join(30)
        puts = 0
        for f in found.get("forgers", []):
            f.stop()
            puts += f.puts
    assert "error" not in found, found["error"]
    assert not found.get("admitted"), found["admitted"]
    assert len(found["refused"]) == 2 * len(LISTENERS)
    assert found["viewed"] > 100  # an observer with its own credentials sees the live run
    assert sorted(found["alive"]) == [(n, True) for n in sorted(LISTENERS)]
    assert len(found["forgers"]) >= len(LISTENERS) and puts > 1000  # the forgers were busy during the run
    for name in clean_series:
        assert np.array_equal(series[name], clean_series[name]), name
    assert summary["error_cm"] == clean_summary["error_cm"]
    assert data_stream(os.path.join(out, "run.mcap")) == data_stream(os.path.join(clean_out, "run.mcap"))
    for name, report in summary["services"].items():  # denied by zenoh: nothing forged ever reached a service
        assert not report.get("rejected"), (name, report.get("rejected"))


def test_hostile_payloads_on_an_open_mesh_change_nothing(tmp_path, clean):
    """Without credentials (secure=False) anyone may put; still, nothing hostile stops a service or the launcher
    and the flight is the clean one: each message is refused and counted by the service it reached."""
    out, found, run = str(tmp_path / "open"), {}, "hostile"
    os.makedirs(out)

    def go(name):
        try:
            ep = outsider.wait_for_endpoints(out, [name])[name]["listen"][0]
            found.setdefault("forgers", []).append(
                outsider.Forger(outsider.outsider_config(ep), run, make=outsider.hostile))
        except Exception as exc:
            found.setdefault("error", []).append((name, repr(exc)))

    threads = [threading.Thread(target=go, args=(n,), daemon=True) for n in LISTENERS]
    for t in threads:
        t.start()
    try:
        summary, series = run_mesh(build(OPTS), out, quiet=True, run_id=run, secure=False)
    finally:
        for t in threads:
            t.join(30)
        for f in found.get("forgers", []):
            f.stop()
    assert "error" not in found, found["error"]
    for name in clean[2]:
        assert np.array_equal(series[name], clean[2][name]), name
    rej = {n: r.get("rejected", {}) for n, r in summary["services"].items()}
    k = lambda s: f"rotorlink/{run}/{s}"  # noqa: E731
    assert rej["onboard"][k(graph.REF_SENT)]
    assert rej["onboard"][k(graph.POSE)]
    assert rej["ground"][k(graph.GPS_SENT)].get("future stamp") and rej["ground"][k(graph.GPS_SENT)]["undecodable"]
    assert rej["launcher"][k(graph.ctl("plant"))]["not JSON"]
    assert rej["launcher"][k(graph.ctl("ground"))]["absurd count"]
    assert rej["logger"][k(graph.ctl("ground"))]["absurd count"]
    assert summary["services"]["logger"]["reason"] == "drained"
    assert summary["services"]["ground"]["fixes_used"] == clean[1]["services"]["ground"]["fixes_used"]


def test_run_dir_is_private_and_lists_endpoints(clean):
    out = clean[0]
    auth = os.path.join(out, security.AUTH_DIR)
    assert stat.S_IMODE(os.stat(auth).st_mode) == 0o700
    for f in os.listdir(auth):
        assert stat.S_IMODE(os.stat(os.path.join(auth, f)).st_mode) == 0o600
    assert not os.path.exists(os.path.join(out, "sock"))  # removed with the run
    from services.mesh.topology import unix_mesh

    topo = unix_mesh(os.path.join(out, "again"), ["a", "b"])
    try:
        assert stat.S_IMODE(os.stat(topo.sock_dir).st_mode) == 0o700  # the sockets' directory is private
    finally:
        topo.cleanup()
    eps = json.loads(open(os.path.join(out, security.ENDPOINTS)).read())
    assert set(eps) == set(LISTENERS)
    assert all(e["listen"] for e in eps.values())


def test_a_second_launcher_on_a_live_run_dir_stops_with_one_line(tmp_path):
    out = str(tmp_path)
    with security.RunDirLock(out):
        (tmp_path / "options.json").write_text("live")
        with pytest.raises(MeshError) as exc:
            run_mesh(build({**OPTS, "duration": 1.0}), out, quiet=True)
        assert "in use by a live run" in str(exc.value) and "\n" not in str(exc.value)
        assert (tmp_path / "options.json").read_text() == "live"


def test_hash_and_question_mark_in_the_out_path(tmp_path):
    out = str(tmp_path / "a#b?c")
    summary, _ = run_mesh(build({**OPTS, "duration": 1.0}), out, quiet=True)
    assert summary["sim_s"] == pytest.approx(1.0)


def test_acl_follows_the_graph():
    cfg = security.acl("plant", "r", {"onboard": [{"usernames": ["onboard"]}], "ground": [{"usernames": ["ground"]}]})
    assert cfg["default_permission"] == "deny"
    rules = {r["id"]: r for r in cfg["rules"]}
    assert "rotorlink/r/heli/cmd" in rules["put-onboard"]["key_exprs"]
    assert "rotorlink/r/heli/cmd" not in rules["put-ground"]["key_exprs"]
    assert rules["put-ground"]["key_exprs"] == ["rotorlink/r/" + s for s in security.owned("ground")]
    assert security.reads("logger") == ["**"] and security.owned("viewer") == ["ctl/viewer"]
    assert "launcher" in security.identities() and "viewer" in security.identities()


def test_credentials_readable_by_others_or_plain_links_with_tls_are_refused(tmp_path):
    auth = security.make_credentials(str(tmp_path))
    assert security.settings("plant", "r", auth_dir=auth)["transport/auth/usrpwd"]["user"] == "plant"
    os.chmod(os.path.join(auth, security.IDENTITIES), 0o644)
    with pytest.raises(security.SecurityError, match="identities.json"):
        security.settings("plant", "r", auth_dir=auth)
    with pytest.raises(security.SecurityError, match="unknown identity"):
        security.settings("intruder", "r", auth_dir=auth)
    with pytest.raises(security.SecurityError, match="not tls/HOST:PORT"):
        security.settings("plant", "r", tls_dir=str(tmp_path), listen=["tcp/127.0.0.1:7447"])
