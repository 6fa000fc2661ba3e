"""Wall-clock flights with faults on a schedule: SIGSTOP / SIGCONT / SIGKILL of a service (or of any process)
once the run's time passes a mark (read from the launcher's progress lines, every 2 s), for the reliability tests
and bench/probe_hang.py."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

_T = re.compile(r"t =\s+([\d.]+) /")


def service_pid(out: str, name: str) -> int | None:
    """The live process of `services.<name>` for the run in `out` (the newest, after respawns)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if f"services.{name}".encode() in argv and any(str(out).encode() in a for a in argv):
            found.append(int(pid))
    return max(found) if found else None


def signal_service(out: str, name: str, sig: int) -> int:
    pid = service_pid(out, name)
    if pid is None:
        raise RuntimeError(f"no live {name} for {out}")
    os.kill(pid, sig)
    return pid


def kill_every_life(out: str, name: str, lives: int, wait_s: float = 10.0):
    """An action: SIGKILL `name`, then each of its respawns as soon as it appears, `lives` kills in all (the
    launcher's respawns used up)."""
    def act():
        killed = None
        for _ in range(lives):
            deadline = time.monotonic() + wait_s
            while (pid := service_pid(out, name)) in (None, killed) and time.monotonic() < deadline:
                time.sleep(0.02)
            if pid in (None, killed):
                return
            os.kill(pid, signal.SIGKILL)
            killed = pid
    return act


def fly(out, args: list[str], duration: float, actions=(), timeout: float = 120.0):
    """`python -m services.launch circle --clock wall --duration D --out OUT *args`; `actions`: (run time s,
    callable) pairs, each called once the progress passes its time. Returns (exit code, stderr, summary or None,
    {action index: wall time it ran})."""
    cmd = [sys.executable, "-m", "services.launch", "circle", "--clock", "wall", "--duration", str(duration),
           "--out", str(out), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    todo = sorted(enumerate(actions), key=lambda a: a[1][0])
    ran: dict[int, float] = {}
    try:
        deadline = time.monotonic() + duration + timeout
        while todo and time.monotonic() < deadline and proc.poll() is None:
            times = [float(m.group(1)) for ln in list(lines) if (m := _T.search(ln))]
            while todo and times and times[-1] >= todo[0][1][0]:
                i, (_, act) = todo.pop(0)
                act()
                ran[i] = time.monotonic()
            time.sleep(0.05)
        proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        proc.kill()
    reader.join(5)
    path = os.path.join(out, "summary.json")
    summary = json.load(open(path)) if os.path.exists(path) and os.path.getsize(path) else None
    return proc.returncode, "".join(lines), summary, ran


def stop_for(out: str, name: str, seconds: float):
    """An action: SIGSTOP the service now, SIGCONT it `seconds` later (on a timer thread)."""
    def act():
        pid = signal_service(out, name, signal.SIGSTOP)
        threading.Timer(seconds, lambda: _cont(pid)).start()
    return act


def _cont(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGCONT)
    except ProcessLookupError:
        pass


def in_sequence(*steps):
    """An action: run (pause s, callable) steps one after the other on a thread, each pause from the step before,
    so that their spacing does not depend on when the progress lines come."""
    def run():
        for pause, act in steps:
            time.sleep(pause)
            act()
    return lambda: threading.Thread(target=run, daemon=True).start()
