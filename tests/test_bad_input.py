"""Every bad path or value a command is given ends in one line on stderr and exit 2, before any work; Ctrl-C at any
moment in exit 130 with no sockets or locks left (docs/errors.md).

A new case joins by adding a row to CASES: an id, the command line ({names} are filled from the fixture's paths)
and a piece of the expected line. The commands run as subprocesses, all at once (none flies).
"""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAUNCH = ["-m", "services.launch", "step", "--duration", "1", "--quiet"]
IN_PROCESS = [*LAUNCH, "--in-process"]

CASES = [  # id, argv after the interpreter, a piece of the one line
    ("config binary", [*IN_PROCESS, "--config", "{binary}"], "--config"),
    ("config directory", [*IN_PROCESS, "--config", "{tmp}"], "is a directory"),
    ("link-config binary", [*IN_PROCESS, "--link-config", "{binary}"], "--link-config"),
    ("out read-only, in-process", [*IN_PROCESS, "--out", "{readonly}/run"], "Read-only file system"),
    ("out read-only, mesh", [*LAUNCH, "--out", "{readonly}/run"], "Read-only file system"),
    ("out an existing file", [*IN_PROCESS, "--out", "{file}"], "not a directory"),
    ("out under a file", [*IN_PROCESS, "--out", "{file}/sub"], "Not a directory"),
    ("live port in use", [*LAUNCH, "--out", "{tmp}/live", "--live", "{busy_port}"], "in use"),
    ("spawn unknown", [*LAUNCH, "--out", "{tmp}/spawn", "--set", "spawn=vfork"], "spawn: unknown"),
    ("sweep spec binary", ["-m", "services.sweep", "{binary}", "-o", "{tmp}/sweep"], "not a text file"),
    ("sweep out an existing file", ["-m", "services.sweep", "{spec}", "-o", "{file}"], "-o"),
    ("replay start nan", ["-m", "services.logger", "replay", "{file}", "--start", "nan"], "--start"),
    ("replay rate inf", ["-m", "services.logger", "replay", "{file}", "--rate", "inf"], "--rate"),
    ("report out read-only", ["-m", "services.analysis", "report", "{file}", "-o", "{readonly}"], "-o"),
    ("report out an existing file", ["-m", "services.analysis", "report", "{file}", "-o", "{file}"], "-o"),
    ("analysis sweep without results", ["-m", "services.analysis", "sweep", "{tmp}"], "no results"),
]


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    (tmp / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (tmp / "a_file").write_text("x")
    (tmp / "spec.toml").write_text('scenario = "step"\nseeds = [0]\n[grid]\n"link.delay" = [0.0]\n')
    readonly = tmp / "ro"
    readonly.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(readonly)],
                             capture_output=True).returncode == 0
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    yield {"tmp": str(tmp), "binary": str(tmp / "binary.toml"), "file": str(tmp / "a_file"),
           "spec": str(tmp / "spec.toml"), "readonly": str(readonly) if mounted else None,
           "busy_port": str(busy.getsockname()[1])}
    busy.close()
    if mounted:
        subprocess.run(["umount", str(readonly)], check=True)


@pytest.fixture(scope="module")
def results(paths):
    """Every case's (exit code, stdout, stderr), the commands run side by side."""
    procs = {}
    for case, argv, _ in CASES:
        if "{readonly}" in " ".join(argv) and paths["readonly"] is None:
            continue
        cmd = [sys.executable, *(a.format(**paths) for a in argv)]
        procs[case] = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = {case: p.communicate(timeout=120) for case, p in procs.items()}
    return {case: (procs[case].returncode, *out[case]) for case in procs}


@pytest.mark.parametrize("case, argv, needle", CASES, ids=[c[0] for c in CASES])
def test_a_bad_path_or_value_is_one_line_and_exit_2(case, argv, needle, results):
    if case not in results:
        pytest.skip("cannot mount a read-only tmpfs here (not root?)")
    code, out, err = results[case]
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err
    assert out == ""  # nothing was flown or written first


# --- Ctrl-C: exit 130 and one line at any moment, no sockets or locks left behind ---------------------------------

def launcher(out, *args, python=()):
    return subprocess.Popen([sys.executable, *python, *LAUNCH, "--out", str(out), *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_as_in_a_terminal)


def _as_in_a_terminal():
    """Ctrl-C as a terminal's foreground job has it: a suite started in the background (`make test &`) ignores
    SIGINT, and so would the launcher, which inherits that (then the Ctrl-C tests saw exit 0)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def leftovers(out) -> list[str]:
    """Sockets, lock files and the sockets' directory under the run dir."""
    found = []
    for root, dirs, files in os.walk(out):
        found += [os.path.join(root, d) for d in dirs if d == "sock"]
        found += [os.path.join(root, f) for f in files if f.endswith((".sock", ".lock"))]
    return found


@pytest.mark.parametrize("after_s", [0.0, 0.15])
def test_ctrl_c_during_the_imports_is_exit_130_and_one_line(after_s, tmp_path):
    """Sent once the launcher's own imports have begun (-X importtime tells when; the interpreter's start-up is
    not the project's), then `after_s` later: the imports of the options take about 0.4 s."""
    proc = launcher(tmp_path / "run", python=["-X", "importtime"])
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "services.usage" in line:
            break
    time.sleep(after_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    said = [ln for ln in "".join(lines).splitlines() + err.splitlines() if not ln.startswith("import time:")]
    assert proc.returncode == 130, said
    assert said == ["interrupted (Ctrl-C)"]
    assert leftovers(tmp_path) == []
    summary = tmp_path / "run" / "summary.json"
    assert not summary.exists() or json.loads(summary.read_text())["status"] == "interrupted"


def test_a_double_ctrl_c_on_the_mesh_is_exit_130_a_summary_and_no_sockets(tmp_path):
    out = tmp_path / "run"
    proc = launcher(out, "--duration", "60")
    deadline = time.monotonic() + 60
    up = ("plant.sock", "aircraft.sock")  # the pace-maker's process: its own or the composed aircraft (sim clock)
    while not [p for n in up for p in (out / "sock").glob(n)] and time.monotonic() < deadline:  # the mesh is up
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # while the first stops the services
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert leftovers(tmp_path) == []
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
