"""Start service processes, watch them with asyncio, and never leave one behind.

Each child runs `[sys.executable, "-m", module, *args]` in its own session (process group), with stdout to
`<run_dir>/<name>.out.log` and stderr through the launcher to `<name>.err.log` (services/mesh/errlog.py). On
Linux the child gets PR_SET_PDEATHSIG=SIGKILL so it dies if the launcher is SIGKILLed (the signal follows the
launcher's *thread* that spawned it: start children from the main/event-loop thread). `await sup.wait()` returns
when all exit 0; the first non-zero exit or death by signal stops the others (SIGTERM to the group, SIGKILL after
`grace` s) and raises ChildFailed with the service name, status and last stderr lines. Cancellation (Ctrl-C in asyncio.run) stops everything too; `stop_all()` is
synchronous and idempotent for finally blocks.

`spawn="fork"` forks each child from a fork server that imported `preload` once (services/mesh/forkserver.py)
instead of exec'ing a new interpreter: same session, death signal, CPUs, logs, exit codes and command line in
/proc. A child with an `env` of its own, or one the fork server cannot start, is exec'd. The fork server's own
stderr goes to `<run_dir>/forkserver.err.log`.
"""
from __future__ import annotations

import asyncio
import collections
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from typing import Sequence

from services.clock import wall_seconds
from services.mesh.errlog import ErrLog
from services.mesh.forkserver import ForkedProc, ForkServer, ForkServerError, set_pdeathsig
from services.usage import deferred_sigint

TAIL_LINES = 20


def describe(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


class ChildFailed(RuntimeError):
    def __init__(self, name: str, returncode: int, tail: str, log_path: str):
        self.name, self.returncode, self.tail, self.log_path = name, returncode, tail, log_path
        super().__init__(f"service {name!r} failed ({describe(returncode)}); last stderr lines "
                         f"({log_path}):\n{tail}")


def _preexec(parent_pid: int, cpus: set[int] | None = None):
    def fn():
        if cpus:  # inherited by every thread the service starts (services/mesh/placement.py)
            os.sched_setaffinity(0, cpus)
        set_pdeathsig(parent_pid)
    return fn


def tail(path: str, n: int = TAIL_LINES) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 64 * 1024))
            lines = collections.deque(f.read().decode(errors="replace").splitlines(), maxlen=n)
    except OSError:
        return ""
    return "\n".join(lines)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen | ForkedProc
    err_log: str
    started: float = 0.0  # wall time of the spawn
    exited: float | None = None  # wall time the exit was seen
    err: ErrLog | None = None

    @property
    def spawn(self) -> str:
        """How it was started: "fork" (from the fork server) or "exec"."""
        return "fork" if isinstance(self.proc, ForkedProc) else "exec"

    @property
    def pid(self) -> int:
        return self.proc.pid


SPAWNS = ("exec", "fork")


class Supervisor:
    """Start the children from one thread, which outlives them: their death signal follows that thread."""

    def __init__(self, run_dir: str | os.PathLike, *, grace: float = 3.0, spawn: str = "exec",
                 preload: Sequence[str] = (), server: ForkServer | None = None):
        """`server`: a fork server started before (services/launch.py starts one before its own imports); its
        children are forked from it, and it is closed with the rest."""
        if spawn not in SPAWNS:
            raise ValueError(f"spawn: unknown {spawn!r}; choose one of {', '.join(SPAWNS)}")
        self.run_dir = os.fspath(run_dir)
        self.grace = grace
        self.spawn, self.preload = spawn, list(preload)
        self.children: dict[str, Child] = {}
        self.forced: list[str] = []  # children that outlived SIGTERM by `grace` and were SIGKILLed
        os.makedirs(self.run_dir, exist_ok=True)
        self._server = server  # else started by the first fork (a run that aborts before pays nothing)

    def start(self, name: str, module: str, args: Sequence[str] = (), *, env: dict | None = None,
              cwd: str | None = None, restart: bool = False, cpus: set[int] | None = None) -> Child:
        """Start a child (on `cpus`, if given); `restart` replaces one that has exited (its logs are appended to)."""
        old = self.children.get(name)
        if old is not None and not (restart and old.proc.poll() is not None):
            raise ValueError(f"service {name!r} already started")
        out_log = os.path.join(self.run_dir, f"{name}.out.log")
        err_log = os.path.join(self.run_dir, f"{name}.err.log")
        mode = "ab" if restart else "wb"
        started = wall_seconds()
        err = ErrLog(name, err_log, mode)  # through the launcher: read even when the log cannot be written
        with open(out_log, mode) as out:
            proc = self._fork(module, args, out, env, cwd, cpus)
            if proc is None:
                proc = subprocess.Popen([sys.executable, "-m", module, *args], stdin=subprocess.DEVNULL,
                                        stdout=out, stderr=subprocess.PIPE, start_new_session=True, env=env,
                                        cwd=cwd, preexec_fn=_preexec(os.getpid(), cpus))
        err.follow(proc)
        child = self.children[name] = Child(name, proc, err_log, started, err=err)
        return child

    def _fork(self, module, args, out, env, cwd, cpus) -> ForkedProc | None:
        """The child forked from the fork server, or None: exec it (not asked, an env of its own, no server)."""
        if self.spawn != "fork" or (env is not None and env != os.environ):  # the zygote imported under its env
            return None
        if self._server is None or self._server.gone:
            self._server = self._new_server()
        r, w = os.pipe()
        try:
            proc = self._server.spawn(module, list(args), out.fileno(), w, cwd, cpus)
        except ForkServerError:
            os.close(r)
            return None
        finally:
            os.close(w)
        proc.stderr = os.fdopen(r, "rb")
        return proc

    def _new_server(self) -> ForkServer:
        return ForkServer(self.preload, os.path.join(self.run_dir, "forkserver.err.log"))

    async def wait(self, on_failure=None) -> None:
        """Return when every child exited 0; raise ChildFailed for the first that did not.

        `on_failure(child)`, if given, is awaited first and answers "restarted" (it started the child again with
        `start(..., restart=True)`: keep watching it), "dropped" (go on without it) or anything else (fail)."""
        loop = asyncio.get_running_loop()

        def watch(c: Child):
            return loop.create_task(self._wait_one(c), name=f"wait-{c.name}")

        pending = {c.name: watch(c) for c in self.children.values()}
        try:
            while pending:
                done, _ = await asyncio.wait(pending.values(), return_when=asyncio.FIRST_COMPLETED)
                for task in done:
                    child = task.result()
                    del pending[child.name]
                    if child.proc.returncode == 0:
                        continue
                    verdict = await on_failure(child) if on_failure is not None else None
                    if verdict == "restarted":
                        pending[child.name] = watch(self.children[child.name])
                    elif verdict != "dropped":
                        if child.err is not None:
                            child.err.join()  # its last lines, copied
                        raise ChildFailed(child.name, child.proc.returncode, tail(child.err_log), child.err_log)
        finally:
            for task in pending.values():
                task.cancel()
            self.stop_all()

    async def _wait_one(self, child: Child) -> Child:
        proc = child.proc
        try:
            fd = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):
            fd = None
        if fd is None:
            while proc.poll() is None:
                await asyncio.sleep(0.05)
            child.exited = wall_seconds()
            return child
        loop = asyncio.get_running_loop()
        exited = loop.create_future()
        loop.add_reader(fd, lambda: exited.done() or exited.set_result(None))
        try:
            if proc.poll() is None:
                await exited
            proc.wait()
            child.exited = wall_seconds()
        finally:
            loop.remove_reader(fd)
            os.close(fd)
        return child

    def terminate(self, name: str) -> None:
        """SIGTERM one live child's process group (its exit is then watched as any other)."""
        child = self.children.get(name)
        if child is not None and child.proc.poll() is None:
            _killpg(child.proc.pid, signal.SIGTERM)

    def stop_all(self, grace: float | None = None) -> None:
        """SIGTERM every live child's process group, SIGKILL what is left after `grace` s, reap all. Idempotent."""
        with deferred_sigint():  # a second Ctrl-C must not leave a child behind
            self._stop_all(self.grace if grace is None else grace)

    def _stop_all(self, grace: float) -> None:
        live = [c for c in self.children.values() if c.proc.poll() is None]
        for c in live:
            _killpg(c.proc.pid, signal.SIGTERM)
        deadline = wall_seconds() + grace
        for c in live:
            try:
                c.proc.wait(timeout=max(0.0, deadline - wall_seconds()))
            except subprocess.TimeoutExpired:
                pass
        for c in live:
            if c.proc.poll() is None:
                self.forced.append(c.name)
            _killpg(c.proc.pid, signal.SIGKILL)  # also any grandchildren left in the group
            c.proc.wait()
        for c in self.children.values():
            if c.err is not None:
                c.err.join()  # its last lines are in the log (or on stderr) before the launcher reads them
        if self._server is not None:
            self._server.close()  # nothing left to fork; a restart starts another
            self._server.keep_log(os.path.join(self.run_dir, "forkserver.err.log"))

    def status(self) -> dict[str, str]:
        return {n: ("running" if c.proc.poll() is None else describe(c.proc.returncode))
                for n, c in self.children.items()}

    async def __aenter__(self) -> "Supervisor":
        return self

    async def __aexit__(self, *exc) -> None:
        self.stop_all()

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass
