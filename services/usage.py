"""Every command's entry point: a bad path or value is one line on stderr and exit 2, Ctrl-C is exit 130.

A command raises UsageError naming the option (OptionError, SpecError and LogFileError are kinds of it), and
`run` prints it. The path checks run before any work, so a bad --out fails before the flight, not after it.
See docs/errors.md.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import tempfile
import threading

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A bad path or value given to a command; the message names the option."""


_held: list[int] = []  # Ctrl-Cs that came during a deferred_sigint block


def run(main, argv=None) -> int:
    """`main(argv)`'s exit code; UsageError and Ctrl-C (also during the imports `main` does) end in one line."""
    _held.clear()
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # one held by the command's start comes here
        code = main(argv)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        code = None
    if code is None or (_held and code != EXIT_INTERRUPTED):
        print("interrupted (Ctrl-C)", file=sys.stderr)
        code = EXIT_INTERRUPTED
    return code


def exit_with(code: int) -> None:
    """A command's `__main__`: exit with `code`; a Ctrl-C from here on changes nothing."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise SystemExit(code)


def read_text(path: str, option: str) -> str:
    """The text of a config file; a directory, a missing, unreadable or binary file is a UsageError."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise UsageError(f"{option} {path!r} does not exist") from None
    except IsADirectoryError:
        raise UsageError(f"{option} {path!r} is a directory, not a file") from None
    except OSError as exc:
        raise UsageError(f"{option} {path!r}: cannot read it ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{option} {path!r} is not a text file (not UTF-8 at byte {exc.start})") from None


def out_dir(path: str, option: str) -> str:
    """Make `path` a directory this process can write into, or raise a UsageError saying why not."""
    if os.path.lexists(path) and not os.path.isdir(path):
        raise UsageError(f"{option} {path!r} exists and is not a directory")
    try:
        os.makedirs(path, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=path)  # write access as it is, root or read-only fs
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option} {path!r}: cannot write there ({exc.strerror or exc})") from None
    return path


def finite(value, option: str):
    """`value` if it is a finite number (None passes)."""
    if value is not None and not math.isfinite(value):
        raise UsageError(f"{option}: must be a finite number, got {value!r}")
    return value


@contextlib.contextmanager
def sigint_after():
    """Hold a Ctrl-C that comes while the block imports the heavy libraries, and raise it as KeyboardInterrupt
    once the block is done. Inside an import it can be lost (a library's `except:` around an optional import
    swallowed it: the run then flew on) or end the process by the signal (exit -2, seen 1 run in 6 on a cold
    start); blocked, it waits as a pending signal and arrives where `run` turns it into exit 130."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def deferred_sigint():
    """Hold Ctrl-C while the block runs (a cleanup that a second Ctrl-C must not cut short); `run` then ends the
    command with exit 130. Not raised after the block: it may run inside an event loop that is stopping."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, lambda *_: _held.append(1))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
