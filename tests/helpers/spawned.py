"""Test child for the supervisor's spawn modes: writes what a service sees of its start to stdout as JSON, then
ends as told (an exit code, an uncaught exception, a SystemExit message, os._exit, its own signal)."""
import json
import os
import signal
import sys

how, value = sys.argv[1], sys.argv[2]
with open(f"/proc/{os.getpid()}/cmdline", "rb") as f:
    cmdline = f.read().rstrip(b"\0").decode().split("\0")
print(json.dumps({
    "name": __name__, "argv": sys.argv, "orig_argv": sys.orig_argv, "cmdline": cmdline, "cwd": os.getcwd(),
    "path0": sys.path[0], "session_leader": os.getsid(0) == os.getpid(), "cpus": sorted(os.sched_getaffinity(0)),
    "fds": sorted(int(f) for f in os.listdir("/proc/self/fd")), "threads": len(os.listdir("/proc/self/task")),
    "mask": sorted(signal.pthread_sigmask(signal.SIG_BLOCK, [])),
    "signals": {s.name: str(signal.getsignal(s)) for s in signal.Signals if s not in (signal.SIGKILL, signal.SIGSTOP)},
}), flush=True)
print("spawned: to stderr", file=sys.stderr, flush=True)
if how == "exit":
    sys.exit(int(value))
if how == "_exit":
    os._exit(int(value))
if how == "message":
    sys.exit(value)
if how == "raise":
    raise RuntimeError(value)
if how == "signal":
    os.kill(os.getpid(), getattr(signal, value))
