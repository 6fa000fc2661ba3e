"""Zenoh plumbing: real processes over peer mode (scouting off, unix sockets), bad payloads, supervisor, exits."""
import argparse
import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh

from services import messages as m
from services.mesh import ChildFailed, Node, Supervisor, add_zenoh_args, build_config, unix_mesh
from services.mesh.topology import tcp_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.timeout(20)


def alive(pid: int) -> bool:
    """psutil-free: a pid is alive if it exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_dead(pid: int, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def sockdir():
    import tempfile, shutil
    d = tempfile.mkdtemp(prefix="rlt-", dir="/tmp")
    yield d
    shutil.rmtree(d, ignore_errors=True)


def cmd(seq):
    return m.Cmd(stamp_ns=seq, seq=seq, lat=0.0, lon=0.0, col=0.0, ped=0.0)


# --- two real processes --------------------------------------------------------------------------------------

@pytest.mark.parametrize("order", [("plant", "onboard"), ("onboard", "plant")])
def test_two_processes_exchange_typed_messages_first_not_lost(tmp_path, order):
    topo = unix_mesh(tmp_path, list(order))
    sup = Supervisor(tmp_path / "logs", grace=1.0)
    try:
        for name in order:
            sup.start(name, "tests.helpers.mesh_peer", [name, "-n", "200", *topo[name].args()], cwd=ROOT)
        asyncio.run(asyncio.wait_for(sup.wait(), 15))
    finally:
        sup.stop_all()
        topo.cleanup()
    for name in order:
        assert f"{name} ok 200" in (tmp_path / "logs" / f"{name}.out.log").read_text()
    assert not any(alive(c.pid) for c in sup.children.values())


# --- bad payloads ---------------------------------------------------------------------------------------------

def test_bad_payloads_are_counted_and_dropped(sockdir, caplog):
    ep = f"unixsock-stream/{sockdir}/a.sock"
    run = "bad"
    cmd_key, unknown_key = m.key(run, "heli/cmd"), m.key(run, "heli/nope")

    async def scenario():
        async with Node(build_config([ep], []), name="rx") as rx, \
                Node(build_config([], [ep]), name="tx") as tx:
            sub = rx.subscribe(m.key(run, "**"))
            pub, other = tx.publisher(cmd_key), tx.publisher(unknown_key)
            await tx.wait_matching([pub, other], 5)
            good0 = m.encode(cmd(0))
            pub.put(cmd(0), 10)
            pub.put_raw(b"\xff\x00 garbage", 11)
            pub.put_raw(good0[:-7], 12)  # truncated JSON
            pub.put_raw(m.encode(m.Pose(stamp_ns=0, seq=0, **{f: 0.0 for f in "x y z u v w phi theta psi p q r".split()})), 13)
            pub.put_raw(b'{"stamp_ns":0,"seq":-1,"lat":0,"lon":0,"col":0,"ped":0}', 14)  # fails validation
            pub.put_raw(good0, None)  # no attachment
            other.put(cmd(5), 15)  # key with no message kind
            pub.put(cmd(1), 16)
            got = [await sub.recv_timeout(5) for _ in range(2)]
            await asyncio.sleep(0.1)  # anything else would have arrived by now
            return got, sub.drain(), dict(rx.bad_counts), rx.callback_errors

    with caplog.at_level(logging.WARNING, logger="rotorlink.mesh"):
        got, rest, bad, errors = asyncio.run(scenario())
    assert [(g.msg, g.t_ns) for g in got] == [(cmd(0), 10), (cmd(1), 16)]
    assert got[0].raw == m.encode(cmd(0)) and got[0].key == cmd_key
    assert rest == []
    assert bad == {cmd_key: 5, unknown_key: 1}
    assert errors == 0
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 2  # once per key (rate-limited)
    assert cmd_key in warnings[0] and "bad cmd message" in warnings[0]
    assert unknown_key in warnings[1] and "no message kind" in warnings[1]


# --- barrier ----------------------------------------------------------------------------------------------------

def test_barrier_releases_late_joiner_and_names_missing(tmp_path):
    names = ["a", "b", "c"]
    topo = unix_mesh(tmp_path, names)
    run = "bar"

    async def service(name, delay):
        await asyncio.sleep(delay)
        async with Node(build_config(topo[name].listen, topo[name].connect), name=name) as node:
            sub = node.subscribe(m.key(run, f"air/{name}"))  # noqa: F841 (declared before the barrier)
            await node.barrier(run, name, names, 8)
            await asyncio.sleep(0.3)  # keep answering late joiners for a moment
            return name

    async def lonely():
        async with Node(build_config([f"unixsock-stream/{topo.sock_dir}/z.sock"], []), name="z") as node:
            await node.barrier(run, "z", ["z", "ghost"], 0.5)

    async def scenario():
        return await asyncio.gather(service("a", 0), service("b", 0), service("c", 0.8))

    try:
        assert asyncio.run(scenario()) == names
        with pytest.raises(TimeoutError, match="ghost"):
            asyncio.run(lonely())
    finally:
        topo.cleanup()


def test_a_blocked_service_released_by_a_forged_status_still_answers_the_late_peer(sockdir):
    """On an open mesh anyone may put Status(service='b', state='running') on ctl/b: it releases a before b
    exists, and a then blocks its event loop in zenoh as a lockstep read does. b, starting late, must still be
    released (an asyncio responder never ran there: b timed out, the hostile test's 'no ready from'), and a
    flood of forged readies gets a bounded number of answers (no amplification)."""
    run, ep = "forged", f"unixsock-stream/{sockdir}/a.sock"
    released, done, errors = threading.Event(), threading.Event(), []
    att = (0).to_bytes(8, "little")
    forged = [(m.key(run, "ctl/b"), m.encode(m.Status(stamp_ns=0, seq=0, service="b", state="running"))),
              (m.key(run, "ctl/c"), m.encode(m.Status(stamp_ns=0, seq=0, service="c", state="ready")))]

    def service_a():
        async def main():
            async with Node(build_config([ep], []), name="a") as node:
                node.subscribe(m.key(run, "air/a"), blocking=True)
                await node.barrier(run, "a", ["a", "b"], 10)
                released.set()
                done.wait(15)  # the event loop blocked, as in a lockstep read

        try:
            asyncio.run(main())
        except Exception as exc:
            errors.append(exc)

    a = threading.Thread(target=service_a, daemon=True)
    a.start()
    with zenoh.open(build_config([], [ep])) as forger:
        deadline = time.monotonic() + 10
        while not released.is_set() and time.monotonic() < deadline:
            for key, data in forged:
                forger.put(key, data, attachment=att)
            time.sleep(0.002)
        assert released.is_set(), errors

        async def service_b():
            async with Node(build_config([], [ep]), name="b") as node:
                await node.barrier(run, "b", ["a", "b"], 3)  # TimeoutError: no ready from ['a'] before the fix
                answers = node.subscribe(m.key(run, "ctl/a"))
                t_end = time.monotonic() + 0.5
                while time.monotonic() < t_end:
                    for key, data in forged:
                        forger.put(key, data, attachment=att)
                    await asyncio.sleep(0.002)
                return sum(1 for item in answers.drain() if item.msg.state == "ready")

        try:
            n = asyncio.run(service_b())
        finally:
            done.set()
            a.join(10)
    assert not errors, errors
    assert 1 <= n <= 0.5 / 0.025 + 5  # at most one answer per period / 2 against ~200 forged readies


# --- node lifecycle ---------------------------------------------------------------------------------------------

def test_node_closes_on_cancellation(sockdir):
    holder = {}

    async def service():
        async with Node(build_config([f"unixsock-stream/{sockdir}/a.sock"], []), name="c") as node:
            holder["node"] = node
            await node.subscribe("rotorlink/x/**").recv()

    async def scenario():
        task = asyncio.create_task(service())
        await asyncio.sleep(0.2)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(scenario())
    assert holder["node"]._session is None


def test_a_cancel_that_comes_with_an_item_is_never_lost():
    """A SIGTERM is a cancel of the service's task. It must end a wait in recv_timeout even when a sample wakes
    the same wait in the same loop turn (asyncio.wait_for on Python 3.11 returned the item and dropped the cancel:
    a stopped logger sat out its whole barrier)."""
    from services.mesh.node import Subscription

    async def trial(turns: int) -> None:
        node = argparse.Namespace(_loop=asyncio.get_running_loop(), _convert=lambda sample, decode: sample)
        sub = Subscription(node, "rotorlink/x/k", True)
        task = asyncio.ensure_future(sub.recv_timeout(10.0))
        await asyncio.sleep(0)
        sub._on_sample("item")  # as zenoh's thread would: queue it and wake the waiter
        for _ in range(turns):
            await asyncio.sleep(0)
        if task.cancel():  # still running: the cancel must win
            with pytest.raises(asyncio.CancelledError):
                await task
        else:
            assert task.result() == "item"

    async def scenario():
        for turns in range(6):
            await trial(turns)

    asyncio.run(scenario())


@pytest.mark.parametrize("extra,code", [([], 0), (["--raise"], 1)])
def test_process_exits_promptly(sockdir, extra, code):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "tests.helpers.mesh_peer", "lonely", *extra,
                           "--listen", f"unixsock-stream/{sockdir}/a.sock"], cwd=ROOT, capture_output=True,
                          timeout=15)
    assert proc.returncode == code, proc.stderr.decode()
    assert time.monotonic() - t0 < 5


def test_sigterm_closes_service_cleanly(sockdir):
    proc = subprocess.Popen([sys.executable, "-m", "tests.helpers.mesh_peer", "onboard", "--timeout", "30",
                             "--listen", f"unixsock-stream/{sockdir}/a.sock"], cwd=ROOT,
                            stderr=subprocess.PIPE)
    try:
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=5)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 1  # CancelledError from run_service, after the session closed


# --- config and topology ----------------------------------------------------------------------------------------

def test_endpoint_validation_names_bad_value(capsys):
    p = add_zenoh_args(argparse.ArgumentParser())
    a = p.parse_args(["--listen", "tcp/127.0.0.1:7000", "--connect", "unixsock-stream//tmp/a.sock",
                      "--connect", "tcp/127.0.0.1:7001"])
    assert a.connect == ["unixsock-stream//tmp/a.sock", "tcp/127.0.0.1:7001"]
    for bad in ["udp/1.2.3.4:5", "tcp/127.0.0.1:99999", "tcp/localhost", "unixsock-stream/" + "x" * 200]:
        with pytest.raises(SystemExit):
            p.parse_args(["--connect", bad])
        assert repr(bad) in capsys.readouterr().err
    with pytest.raises(ValueError, match="same endpoint"):
        build_config(["tcp/127.0.0.1:7000"], ["tcp/127.0.0.1:7000"])
    cfg = build_config(["tcp/127.0.0.1:7000"], [])
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("mode") == '"peer"'


def test_user_config_cannot_enable_multicast(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ scouting: { multicast: { enabled: true } }, timestamping: { enabled: { peer: true } } }')
    cfg = build_config([], [], config_file=f)
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert "true" in cfg.get_json("timestamping/enabled")  # the file's other settings survive


def test_topologies_form_a_chain_without_self_connection(tmp_path):
    names = ["plant", "onboard", "ground", "link", "logger"]
    long_dir = tmp_path / ("d" * 90)
    long_dir.mkdir()
    for topo in (unix_mesh(tmp_path, names), unix_mesh(long_dir, names), tcp_mesh(names)):
        try:
            seen = []
            for n in names:
                ep = topo[n]
                assert len(ep.listen) == 1 and not set(ep.listen) & set(ep.connect)
                assert ep.connect == seen
                seen = seen + ep.listen
                for e in ep.listen:
                    if e.startswith("unixsock-stream/"):
                        assert len(e) - len("unixsock-stream/") <= 107
        finally:
            topo.cleanup()


# --- supervisor -------------------------------------------------------------------------------------------------

def _start_sleepers(sup, **extra):
    for name, args in {"alpha": [], "beta": ["--ignore-term"], "gamma": [], **extra}.items():
        sup.start(name, "tests.helpers.sleeper", args, cwd=ROOT)


def test_supervisor_reports_killed_child_and_leaves_no_orphan(tmp_path):
    sup = Supervisor(tmp_path, grace=0.5)

    async def scenario():
        _start_sleepers(sup)
        await asyncio.sleep(0.5)
        os.kill(sup.children["gamma"].pid, signal.SIGKILL)
        await sup.wait()

    try:
        with pytest.raises(ChildFailed) as info:
            asyncio.run(scenario())
    finally:
        sup.stop_all()
    err = info.value
    assert err.name == "gamma" and err.returncode == -signal.SIGKILL
    assert "'gamma'" in str(err) and "SIGKILL" in str(err) and "sleeper: last words" in str(err)
    for c in sup.children.values():
        assert not alive(c.pid), c.name


def test_supervisor_reports_nonzero_exit(tmp_path):
    sup = Supervisor(tmp_path, grace=0.5)
    try:
        _start_sleepers(sup, delta=["--seconds", "0.3", "--code", "3"])
        with pytest.raises(ChildFailed, match=r"'delta' failed \(exit code 3\)"):
            asyncio.run(sup.wait())
    finally:
        sup.stop_all()
    assert not any(alive(c.pid) for c in sup.children.values())


def test_supervisor_all_ok_and_cancellation(tmp_path):
    sup = Supervisor(tmp_path / "ok")
    sup.start("a", "tests.helpers.sleeper", ["--seconds", "0.2"], cwd=ROOT)
    sup.start("b", "tests.helpers.sleeper", ["--seconds", "0.1"], cwd=ROOT)
    asyncio.run(sup.wait())
    assert sup.status() == {"a": "exit code 0", "b": "exit code 0"}

    sup2 = Supervisor(tmp_path / "cancel", grace=0.5)

    async def scenario():
        _start_sleepers(sup2)
        task = asyncio.create_task(sup2.wait())
        await asyncio.sleep(0.5)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(scenario())
    assert not any(alive(c.pid) for c in sup2.children.values())


@pytest.mark.parametrize("spawn", ["exec", "fork"])
def test_launcher_sigint_and_sigkill_leave_no_orphans(tmp_path, spawn):
    launcher = textwrap.dedent(f"""
        import asyncio, sys
        from services.mesh import Supervisor
        async def main():
            sup = Supervisor({str(tmp_path)!r}, grace=0.5, spawn={spawn!r})
            try:
                for n in ("a", "b"):
                    print(sup.start(n, "tests.helpers.sleeper", [], cwd={ROOT!r}).pid, flush=True)
                print(sup._server.proc.pid if sup._server else sup.children["a"].pid, flush=True)
                await sup.wait()
            finally:
                sup.stop_all()
        asyncio.run(main())
    """)
    # forked: the launcher's death kills the fork server, whose death kills its children
    for sig in (signal.SIGINT, signal.SIGKILL) if spawn == "exec" else (signal.SIGKILL,):
        proc = subprocess.Popen([sys.executable, "-c", launcher], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, preexec_fn=_default_sigint)
        try:
            pids = [int(proc.stdout.readline()) for _ in range(3)]
            time.sleep(0.3)
            proc.send_signal(sig)
            proc.wait(timeout=5)
            for pid in pids:
                assert wait_dead(pid), f"orphan {pid} after {sig.name}"
        finally:
            proc.kill()
            proc.wait()
            proc.stdout.close()


def _default_sigint():
    # A shell without job control starts background jobs with SIGINT ignored, and Python keeps it so: give the
    # child a normal Ctrl-C, as a terminal would.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


# --- spawn modes ------------------------------------------------------------------------------------------------

ENDINGS = {"code": ["exit", "3"], "os-exit": ["_exit", "7"], "message": ["message", "bye"],
           "raise": ["raise", "boom"], "signal": ["signal", "SIGTERM"]}


def _spawned(run_dir, spawn: str) -> dict:
    """Each ending of tests/helpers/spawned.py started by `spawn`, waited for as the launcher waits (pidfd), "code"
    restarted once: {name: (how started, return code, what it saw at start, last stderr line, stdout lines)}."""
    sup = Supervisor(run_dir, grace=0.5, spawn=spawn)

    async def dropped(child):
        if child.name == "code" and child.pid == first:
            sup.start("code", "tests.helpers.spawned", ENDINGS["code"], cwd=ROOT, restart=True)
            return "restarted"
        return "dropped"

    try:
        for name, args in ENDINGS.items():
            sup.start(name, "tests.helpers.spawned", args, cwd=ROOT, cpus={0} if name == "code" else None)
        first = sup.children["code"].pid
        asyncio.run(asyncio.wait_for(sup.wait(dropped), 10))
    finally:
        sup.stop_all()
    out = {}
    for name, c in sup.children.items():
        lines = (run_dir / f"{name}.out.log").read_text().splitlines()
        out[name] = (c.spawn, c.proc.returncode, json.loads(lines[0]),
                     (run_dir / f"{name}.err.log").read_text().splitlines()[-1], len(lines))
    return out


def test_a_forked_child_starts_and_ends_as_an_execd_one(tmp_path):
    forked, execd = _spawned(tmp_path / "fork", "fork"), _spawned(tmp_path / "exec", "exec")
    assert {n: v[0] for n, v in forked.items()} == dict.fromkeys(ENDINGS, "fork")
    assert {n: v[1:] for n, v in forked.items()} == {n: v[1:] for n, v in execd.items()}
    assert {n: v[1] for n, v in forked.items()} == {"code": 3, "os-exit": 7, "message": 1, "raise": 1,
                                                     "signal": -signal.SIGTERM}
    code, raised = forked["code"], forked["raise"]
    seen = code[2]
    assert seen["name"] == "__main__"
    assert seen["cmdline"] == [sys.executable, "-m", "tests.helpers.spawned", "exit", "3"]
    assert seen["argv"] == [os.path.join(ROOT, "tests", "helpers", "spawned.py"), "exit", "3"]
    assert seen["session_leader"] and seen["cpus"] == [0] and seen["threads"] == 1 and seen["fds"] == [0, 1, 2, 3]
    assert seen["signals"]["SIGTERM"] == "0" and seen["signals"]["SIGPIPE"] == "1"  # defaults, as exec gives
    assert code[4] == 2  # restarted: its stdout log appended to
    assert raised[3] == "RuntimeError: boom" and forked["message"][3] == "bye"  # stderr through the launcher


def test_a_logger_told_to_stop_settles_on_a_mesh_that_is_never_quiet():
    """An outsider's flood never goes quiet: the told logger took what was in flight until it did, for ever."""
    from services.logger.service import _settle

    class Flood:
        def drain(self):
            return [object()]

    taken = []
    t0 = time.monotonic()
    asyncio.run(asyncio.wait_for(_settle(Flood(), taken.extend, limit_s=0.3), 5))
    assert taken and time.monotonic() - t0 < 2


def test_a_logger_that_ignores_stop_is_told_again_then_terminated(monkeypatch):
    """The launcher's stop is said until the logger is gone, and a logger that outlives LOGGER_STOP_S is
    terminated: the run ends, with a fault, never waits on an observer."""
    from services import mesh_run
    from services.options import build

    monkeypatch.setattr(mesh_run, "LOGGER_GRACE_S", 0.0)
    monkeypatch.setattr(mesh_run, "LOGGER_STOP_S", 0.5)
    monkeypatch.setattr(mesh_run, "LOGGER_STOP_EVERY_S", 0.05)

    class Proc:
        def __init__(self, code):
            self.returncode = code

        def poll(self):
            return self.returncode

    class Sup:
        def __init__(self):
            self.children = {"plant": argparse.Namespace(proc=Proc(0)), "logger": argparse.Namespace(proc=Proc(None))}
            self.terminated = []

        def terminate(self, name):
            self.terminated.append(name)
            self.children[name].proc.returncode = -15

    class Node:
        said = []

        def status(self, run, me, state, message=""):
            self.said.append(state)

    run = mesh_run.Run(build({"scenario": "step", "duration": 1.0}), "/nonexistent", "r", quiet=True)
    run.sup, run._node = Sup(), Node()
    asyncio.run(asyncio.wait_for(run._stop_logger_when_alone(), 5))
    assert run.sup.terminated == ["logger"] and Node.said.count("stop") >= 5
    assert [f.source for f in run.faults] == ["logger"] and "terminated" in run.faults[0].what
    verdict = asyncio.run(run._on_failure(argparse.Namespace(name="logger", proc=run.sup.children["logger"].proc)))
    assert verdict == "dropped"
