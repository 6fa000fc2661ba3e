"""Every bad path or value a command is given ends in one line on stderr and exit 2, before any work (docs/errors.md).

A new case joins by adding a row to CASES: an id, the command line ({names} are filled from the fixture's paths)
and a piece of the expected line. The commands run as subprocesses, all at once (none flies).
"""
import os
import socket
import subprocess
import sys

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
