"""A run's result files: summary.json small and first, then timeseries.npz, then the whole summary.

summary.json is reserved (RESERVE_BYTES) before the flight, so its headline can be written over it in place even
once the flight has filled the disk. The other files are written whole or not at all (a temporary file, renamed).
A file that cannot be written is named in the summary's `problems`, and a full disk also sets `disk_full`.
See docs/errors.md.
"""
from __future__ import annotations

import errno
import json
import os

SUMMARY = "summary.json"
SERIES = "timeseries.npz"
RESERVE_BYTES = 16 * 1024
HEADLINE = ("status", "scenario", "controller", "delay_s", "seed", "mode", "clock", "run_id", "sim_s", "wall_s",
            "error_cm", "failed", "disk_full", "problems", "respawns", "log_segments")
MAX_FAULTS = 40  # in the headline; the whole summary has all


def reserve(out: str) -> None:
    """Claim summary.json's space now (status "running"); OSError if the directory cannot take it."""
    with open(os.path.join(out, SUMMARY), "wb") as f:
        f.write(_padded({"status": "running"}))


def headline(summary: dict) -> dict:
    """The part of a summary that always fits the reservation."""
    out = {k: summary[k] for k in HEADLINE if k in summary}
    faults = summary.get("faults", [])
    out["faults"] = faults[:MAX_FAULTS]
    if len(faults) > MAX_FAULTS:
        out["faults_left_off"] = len(faults) - MAX_FAULTS
    return out


def write_headline(out: str, summary: dict) -> None:
    """Write the headline over the reserved summary.json in place (no new blocks needed); OSError if not."""
    data = _padded(headline(summary)).rstrip()
    path = os.path.join(out, SUMMARY)
    with open(path, "r+b" if os.path.exists(path) else "wb") as f:
        f.write(data + b"\n")
        f.truncate()


def write_run(out: str, summary: dict, series: dict | None = None) -> list[str]:
    """summary.json (the headline first, the whole last) and timeseries.npz. Returns what could not be written,
    also named in the summary. Never raises OSError."""
    problems = list(summary.get("problems", []))
    _guard(problems, out, lambda: os.makedirs(out, exist_ok=True))

    def noted() -> None:  # the problems so far into the summary, and into the headline on disk
        if problems:
            summary["problems"] = problems
            summary["disk_full"] = summary.get("disk_full", False) or any("disk full" in p for p in problems)
            _guard([], SUMMARY, lambda: write_headline(out, summary))

    _guard(problems, SUMMARY, lambda: write_headline(out, summary))
    if series is not None:
        import numpy as np

        if _guard(problems, SERIES, lambda: _whole(os.path.join(out, SERIES), lambda f: np.savez(f, **series))):
            noted()
    whole = lambda f: f.write(json.dumps(summary, indent=2).encode())  # noqa: E731
    if _guard(problems, f"{SUMMARY} (in full)", lambda: _whole(os.path.join(out, SUMMARY), whole)):
        noted()
    return problems


def describe(exc: OSError) -> str:
    """"disk full" for ENOSPC/EDQUOT (what the user must act on), else the system's words."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "disk full"
    return exc.strerror or str(exc)


def _guard(problems: list, name: str, write) -> bool:
    """Run `write`; an OSError becomes a line in `problems`. True if it failed."""
    try:
        write()
    except OSError as exc:
        problems.append(f"{name}: not written ({describe(exc)})")
        return True
    return False


def _whole(path: str, write) -> None:
    tmp = path + ".tmp"
    try:
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)  # a partial file would take the space the headline may still need
        except OSError:
            pass
        raise


def _padded(obj: dict) -> bytes:
    data = json.dumps(obj, indent=1).encode()
    while len(data) > RESERVE_BYTES - 1 and obj.get("faults"):  # many faults: the first ones, and how many more
        obj = {**obj, "faults": obj["faults"][: len(obj["faults"]) // 2],
               "faults_left_off": obj.get("faults_left_off", 0) + len(obj["faults"]) - len(obj["faults"]) // 2}
        data = json.dumps(obj, indent=1).encode()
    return data.ljust(RESERVE_BYTES - 1) + b"\n"
