"""Endpoints of a connected peer mesh: service i listens on its own endpoint and connects to those of 0..i-1.

No session ever listens and connects on the same endpoint (that would duplicate messages). Unix socket paths
are limited to ~107 bytes, so sockets go in `<run_dir>/sock` only when that path is short enough, else in a short
fresh directory under /tmp (call `Topology.cleanup()` when done).
"""
from __future__ import annotations

import os
import shutil
import socket
import tempfile
from dataclasses import dataclass, field
from typing import Sequence

from services.mesh.zconfig import MAX_UNIX_PATH, endpoint_args


@dataclass(frozen=True)
class Endpoints:
    listen: list[str]
    connect: list[str]

    def args(self) -> list[str]:
        """`--listen ... --connect ...` for a child service's command line."""
        return endpoint_args(self.listen, self.connect)


@dataclass
class Topology:
    services: dict[str, Endpoints]
    sock_dir: str | None = None
    _owned_dir: bool = field(default=False, repr=False)

    def __getitem__(self, name: str) -> Endpoints:
        return self.services[name]

    def cleanup(self) -> None:
        """Remove the socket files (a service killed mid-run leaves its socket behind) and their directory."""
        if not self.sock_dir:
            return
        if self._owned_dir:
            shutil.rmtree(self.sock_dir, ignore_errors=True)
            return
        for eps in self.services.values():
            for ep in eps.listen:
                if ep.startswith("unixsock-stream/"):
                    path = ep[len("unixsock-stream/"):]
                    for name in (path, path + ".lock"):  # zenoh keeps a lock file beside each socket
                        try:
                            os.unlink(name)
                        except OSError:
                            pass
        try:
            os.rmdir(self.sock_dir)
        except OSError:
            pass


def _chain(names: Sequence[str], endpoint_of) -> dict[str, Endpoints]:
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate service names in {list(names)}")
    eps = [endpoint_of(i, n) for i, n in enumerate(names)]
    return {n: Endpoints(listen=[eps[i]], connect=eps[:i]) for i, n in enumerate(names)}


def unix_mesh(run_dir: str | os.PathLike, names: Sequence[str]) -> Topology:
    longest = max((len(os.fsencode(n)) for n in names), default=0) + len(".sock") + 1
    sock_dir = os.path.join(os.path.abspath(run_dir), "sock")
    owned = False
    # zenoh reads '#' and '?' in an endpoint as the start of its config or metadata
    if len(os.fsencode(sock_dir)) + longest > MAX_UNIX_PATH or "#" in sock_dir or "?" in sock_dir:
        sock_dir, owned = tempfile.mkdtemp(prefix="rl-", dir="/tmp"), True  # mode 0700
    else:
        os.makedirs(sock_dir, mode=0o700, exist_ok=True)
        os.chmod(sock_dir, 0o700)  # only the owner may connect (makedirs honours the umask)
    for n in names:  # a stale socket file from an earlier run makes listen fail
        try:
            os.unlink(os.path.join(sock_dir, f"{n}.sock"))
        except FileNotFoundError:
            pass
    services = _chain(names, lambda i, n: f"unixsock-stream/{os.path.join(sock_dir, n)}.sock")
    return Topology(services, sock_dir, owned)


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """n distinct free ports (bound then released: a small race with other programs remains)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def tcp_mesh(names: Sequence[str], host: str = "127.0.0.1") -> Topology:
    ports = free_tcp_ports(len(names), host)
    return Topology(_chain(names, lambda i, n: f"tcp/{host}:{ports[i]}"))
