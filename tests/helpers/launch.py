"""Start `python -m services.launch` as a subprocess from the repository root."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def launch(out, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.launch", *args, "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
