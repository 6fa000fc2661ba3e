"""A service's stderr through the launcher: a pipe, copied line by line to `<name>.err.log` by a thread.

When the log cannot be written (a full disk, a read-only directory) the lines go to the launcher's own stderr,
prefixed by the service's name, so the user still reads why a service stopped; and a service never dies on a
write to its stderr.
"""
from __future__ import annotations

import subprocess
import sys
import threading

from services.outputs import describe


class ErrLog:
    """Copies `proc`'s stderr (a pipe) to `path` (mode "wb" or "ab") until the pipe closes."""

    def __init__(self, name: str, path: str, mode: str):
        self.name, self.path = name, path
        self._prefix = f"{name}: ".encode()
        try:
            self._file = open(path, mode)
        except OSError as exc:
            self._file = None
            self._fallback(exc)
        self._thread: threading.Thread | None = None

    def follow(self, proc: subprocess.Popen) -> None:
        self._thread = threading.Thread(target=self._copy, args=(proc.stderr,), name=f"stderr-{self.name}",
                                        daemon=True)
        self._thread.start()

    def join(self, timeout: float = 1.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def _copy(self, pipe) -> None:
        with pipe:
            for line in pipe:
                if self._file is not None:
                    try:
                        self._file.write(line)
                        self._file.flush()
                        continue
                    except OSError as exc:
                        self._fallback(exc)
                _say(line if line.startswith(self._prefix) else self._prefix + line)
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass

    def _fallback(self, exc: OSError) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None
        _say(f"launcher: cannot write {self.path} ({describe(exc)}); {self.name}'s stderr follows here\n".encode())


def _say(data: bytes) -> None:
    try:
        sys.stderr.buffer.write(data)
        sys.stderr.buffer.flush()
    except (OSError, ValueError, AttributeError):  # no stderr left to tell
        pass
