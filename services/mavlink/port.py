"""The MAVLink endpoint's socket (the shells' only I/O): non-blocking, one of config.SCHEMES.

`udpin` replies to the address it last heard from; `tcpin` serves one client at a time. An endpoint that cannot be
opened raises PortError naming it (the launcher's one line, exit 2).
"""
from __future__ import annotations

import socket

from services.mavlink.config import parse_endpoint

CONNECT_TIMEOUT_S = 2.0


class PortError(OSError):
    pass


class Port:
    def __init__(self, endpoint: str, field: str = "mavlink.endpoint"):
        try:
            self.scheme, host, port = parse_endpoint(endpoint, field)
        except ValueError as exc:
            raise PortError(str(exc)) from None
        self.endpoint = endpoint
        self.peer = None  # udp: where to send
        self._listen = None
        self.sock = None
        try:
            if self.scheme in ("udpin", "udpout"):
                self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.scheme == "udpin":
                    self.sock.bind((host, port))
                else:
                    self.peer = (socket.gethostbyname(host), port)
                self.sock.setblocking(False)
            elif self.scheme == "tcp":
                self.sock = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
                self.sock.setblocking(False)
            else:
                self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listen.bind((host, port))
                self._listen.listen(1)
                self._listen.setblocking(False)
        except OSError as exc:
            self.close()
            raise PortError(f"{field} {endpoint!r}: cannot be opened ({exc.strerror or exc})") from None

    def fileno(self) -> int:
        return (self.sock or self._listen).fileno()

    @property
    def datagrams(self) -> bool:
        """Each chunk recv gives is whole messages (UDP): a broken one must not spill into the next."""
        return self.scheme in ("udpin", "udpout")

    @property
    def can_send(self) -> bool:
        """There is a peer to send to (udpin: once it spoke; tcpin: once a client connected)."""
        return self.sock is not None and (self.peer is not None or self.scheme in ("tcp", "tcpin"))

    def recv(self) -> list[bytes]:
        """What has arrived, per datagram or read ([] if nothing); never raises on a peer's failure."""
        if self._listen is not None and self.sock is None:
            try:
                self.sock, _ = self._listen.accept()
                self.sock.setblocking(False)
            except OSError:
                return []
        chunks = []
        for _ in range(256):  # bounded: a flood cannot keep the loop here
            try:
                if self.scheme in ("udpin", "udpout"):
                    data, addr = self.sock.recvfrom(65536)
                    if self.scheme == "udpin":
                        self.peer = addr
                else:
                    data = self.sock.recv(65536)
                    if not data:
                        self._lost()
                        break
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ECONNREFUSED from a udpout peer not listening yet, a reset TCP peer
                if self.scheme in ("tcp", "tcpin"):
                    self._lost()
                break
            chunks.append(data)
        return chunks

    def send(self, data: bytes) -> None:
        try:
            if self.scheme in ("udpin", "udpout"):
                if self.peer is not None:
                    self.sock.sendto(data, self.peer)
            elif self.sock is not None:
                self.sock.send(data)
        except OSError:  # nobody listening, a full buffer: MAVLink telemetry is best effort
            pass

    def _lost(self) -> None:
        if self._listen is not None and self.sock is not None:  # tcpin: wait for the next client
            self.sock.close()
            self.sock = None

    def close(self) -> None:
        for s in (self.sock, self._listen):
            if s is not None:
                s.close()
        self.sock = self._listen = None
