"""A fork server (zygote): one fresh interpreter imports the services' modules once and forks each service from
there, instead of a new `python -m module` per service (each ~0.4 CPU-s of imports).

The zygote is exec'd by the launcher (`python -c ZYGOTE`), so it has none of the launcher's
threads or zenoh session; numpy's OpenBLAS workers stop themselves before a fork (pthread_atfork). It talks to the
launcher over a SOCK_SEQPACKET socketpair: a request is one JSON message (module, args, cwd, cpus) carrying the
child's stdout and stderr as SCM_RIGHTS; the replies are the child's pid, and later its exit code
(os.waitstatus_to_exitcode: negative for a signal), which only the zygote, its parent, can reap.

A child gets what `subprocess.Popen([python, -m, module, *args], start_new_session=True)` gives: its own session,
PR_SET_PDEATHSIG (the zygote dies with the launcher, the child with the zygote), the signal dispositions and mask
the zygote started with, sys.argv, `__name__ == "__main__"` (runpy) and Python's own handling of its exit. Its
/proc/<pid>/cmdline is rewritten to `python -m module args` (in the room the zygote's padded argv reserved), so
tools and tests find a service by its command line as before.
"""
from __future__ import annotations

import array
import ctypes
import importlib
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

PAD = 32 * 1024  # bytes of argv the zygote reserves for its children's command lines
MAX_MSG = 64 * 1024


class ForkServerError(RuntimeError):
    """The fork server is gone or refused a request: the caller starts the child by exec instead."""


def set_pdeathsig(parent_pid: int) -> None:
    """SIGKILL this process when its parent dies (Linux); exit at once if the parent is gone already."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)


# --- the launcher's side ---------------------------------------------------------------------------------------

class ForkServer:
    """The launcher's handle on one zygote. Start it from the thread that will outlive the children (its
    PR_SET_PDEATHSIG follows that thread)."""

    def __init__(self, preload: list[str] = (), err_log: str | None = None):
        """`err_log`: where the zygote's own stderr goes (its imports' warnings), else the caller's stderr."""
        self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        parent = os.getpid()
        try:
            err = open(err_log, "ab") if err_log else None
        except OSError:
            err = None
        with theirs:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", ZYGOTE, str(theirs.fileno()), ",".join(preload), "x" * PAD],
                pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                start_new_session=True, preexec_fn=lambda: set_pdeathsig(parent))
        if err is not None:
            err.close()
        self.err_log = err_log
        self._codes: dict[int, int] = {}
        self._pids: list[int] = []
        self._lock = threading.Lock()
        self.gone = False

    def spawn(self, module: str, args: list[str], stdout: int, stderr: int, cwd: str | None,
              cpus: set[int] | None) -> "ForkedProc":
        """Fork `python -m module args` with these fds as its stdout and stderr; its ForkedProc."""
        req = json.dumps({"module": module, "args": list(args), "cwd": cwd, "cpus": sorted(cpus or ())}).encode()
        with self._lock:
            if self.gone:
                raise ForkServerError("the fork server has exited")
            try:
                fds = array.array("i", [stdout, stderr])
                self._sock.sendmsg([req], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, fds)])
            except OSError as exc:
                self._lost()
                raise ForkServerError(f"the fork server is gone ({exc})") from None
            while not self._pids:
                if not self._pump(None):
                    raise ForkServerError(f"the fork server did not start {module}")
            return ForkedProc(self, self._pids.pop())

    def code(self, pid: int, timeout: float | None) -> int | None:
        """The exit code of `pid`, waiting up to `timeout` s (None: until it comes) for the zygote to report it."""
        deadline = None if timeout is None else _now() + timeout
        with self._lock:
            while pid not in self._codes:
                left = None if deadline is None else max(0.0, deadline - _now())
                if not self._pump(left) and (left == 0.0 or self.gone):
                    break
            return self._codes.get(pid)

    def _pump(self, timeout: float | None) -> bool:
        """Read the zygote's messages that are there (or come within `timeout`); False if none came."""
        if self.gone:
            return False
        got = False
        while True:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return got
            try:
                data = self._sock.recv(MAX_MSG)
            except OSError:
                data = b""
            if not data:
                self._lost()
                return got
            msg = json.loads(data)
            if "pid" in msg:
                self._pids.append(msg["pid"])
            elif "exit" in msg:
                self._codes[msg["exit"]] = msg["code"]
            else:
                self._pids.append(None)  # a refused fork: spawn raises
            got, timeout = True, 0.0

    def _lost(self) -> None:
        """The zygote died: its children died with it (PR_SET_PDEATHSIG); their codes are SIGKILL's."""
        self.gone = True
        self._sock.close()
        self.proc.wait()

    def lost_code(self, pid: int) -> int:
        return self._codes.setdefault(pid, -signal.SIGKILL)

    def close(self) -> None:
        """End the zygote (children still running die with it) and reap it, so that the CPU time of the children
        it reaped is counted in the launcher's."""
        with self._lock:
            if not self.gone:
                self.gone = True
                self._sock.close()
                self.proc.kill()  # it may be importing still; it has nothing to finish
                self.proc.wait()


    def keep_log(self, path: str) -> None:
        """Move the zygote's stderr log to `path` (one started before its run directory was known wrote it
        elsewhere); nothing if it is there already or cannot be moved."""
        if self.err_log and os.path.abspath(self.err_log) != os.path.abspath(path):
            try:
                shutil.move(self.err_log, path)
                self.err_log = path
            except OSError:
                pass


class ForkedProc:
    """What the Supervisor uses of a subprocess.Popen, for a child of the zygote."""

    def __init__(self, server: ForkServer, pid: int | None):
        if pid is None:
            raise ForkServerError("the fork server could not fork")
        self.server, self.pid = server, pid
        self.returncode: int | None = None
        self.stderr = None  # the launcher's end of the child's stderr pipe, set by the caller

    def poll(self) -> int | None:
        return self.wait(0.0) if self.returncode is None else self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            code = self.server.code(self.pid, timeout)
            if code is None and self.server.gone:
                code = self.server.lost_code(self.pid)
            if code is None:
                if timeout == 0.0:
                    return None
                raise subprocess.TimeoutExpired(f"forked {self.pid}", timeout)
            self.returncode = code
        return self.returncode


def _now() -> float:
    return time.monotonic()


# --- the zygote ------------------------------------------------------------------------------------------------

def _serve(sock: socket.socket) -> dict | None:
    """Fork a child per request; report pids and exit codes. Returns the request in a child, None at the end."""
    dispositions = {s: signal.getsignal(s) for s in signal.valid_signals()
                    if s not in (signal.SIGKILL, signal.SIGSTOP)}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    pidfds: dict[int, int] = {}  # pidfd -> pid
    while True:
        ready, _, _ = select.select([sock, *pidfds], [], [])
        for fd in ready:
            if fd in pidfds:
                pid = pidfds.pop(fd)
                os.close(fd)
                _, status = os.waitpid(pid, 0)
                sock.send(json.dumps({"exit": pid, "code": os.waitstatus_to_exitcode(status)}).encode())
                continue
            try:
                data, fds, _, _ = socket.recv_fds(sock, MAX_MSG, 2)
            except OSError:
                data, fds = b"", []
            if not data:  # the launcher is gone or done
                return None
            req = json.loads(data)
            r, w = os.pipe()
            try:
                pid = os.fork()
            except OSError as exc:
                for f in (*fds, r, w):
                    os.close(f)
                sock.send(json.dumps({"error": str(exc)}).encode())
                continue
            if pid == 0:
                os.close(r)
                sock.close()
                _become(req, fds, w, list(pidfds), dispositions, mask)
                return req
            for f in (*fds, w):
                os.close(f)
            os.read(r, 1)  # its session and fds are set (or it died): now it can be signalled as a group
            os.close(r)
            pidfds[os.pidfd_open(pid)] = pid
            sock.send(json.dumps({"pid": pid}).encode())


def _become(req: dict, fds: list[int], ready: int, own: list[int], dispositions: dict, mask) -> None:
    """In the child: the session, death signal, CPUs, fds, signals and argv of `python -m module args`."""
    parent = os.getppid()
    os.setsid()
    set_pdeathsig(parent)
    if req["cpus"]:
        os.sched_setaffinity(0, req["cpus"])
    null = os.open(os.devnull, os.O_RDONLY)
    for src, dst in ((null, 0), (fds[0], 1), (fds[1], 2)):
        os.dup2(src, dst)
    for f in (null, *fds, *own):
        os.close(f)
    for s, handler in dispositions.items():  # the zygote's start: what a fresh `python -m` has
        if handler is not None and signal.getsignal(s) is not handler:
            signal.signal(s, handler)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if req["cwd"]:
        os.chdir(req["cwd"])
    os.write(ready, b"1")
    os.close(ready)
    argv = [sys.executable, "-m", req["module"], *req["args"]]
    _set_cmdline(argv)
    sys.argv = ["-m", *req["args"]]  # runpy puts the module's file in argv[0], as -m does
    sys.orig_argv = argv
    sys.path[0] = os.getcwd()  # -m's first path entry: the working directory (-c's is "")
    importlib.invalidate_caches()


def _set_cmdline(argv: list[str]) -> None:
    """Write `argv` over this process's argv area, which /proc/<pid>/cmdline shows (NUL-padded, truncated to the
    zygote's reserved room)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48 and 49 of proc(5)
    except (OSError, IndexError, ValueError):
        return
    if not 0 < start < end:
        return
    room = end - start
    data = b"\0".join(os.fsencode(a) for a in argv)[:room - 1]
    ctypes.memmove(start, data + b"\0" * (room - len(data)), room)


def _preload(modules: list[str]) -> None:
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - the child imports it again and reports the error as exec would
            pass


ZYGOTE = "from services.mesh.forkserver import zygote; zygote()"  # -c, not -m: services.mesh imports this module


def zygote() -> None:
    """The fork server's process: preload, then serve; in each child, run its module as `python -m` would (Python
    ends it as it ends `python -m`: exit codes, tracebacks, a KeyboardInterrupt's SIGINT)."""
    import runpy

    sock = socket.socket(fileno=int(sys.argv[1]))
    _preload([m for m in sys.argv[2].split(",") if m])
    _set_cmdline([sys.executable, "-c", ZYGOTE])
    request = _serve(sock)
    if request is not None:
        runpy.run_module(request["module"], run_name="__main__", alter_sys=True)
