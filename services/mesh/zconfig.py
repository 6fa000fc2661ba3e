"""Zenoh configuration of one service: peer mode, no multicast scouting, explicit endpoints.

`build_config` is the only place a `zenoh.Config` is made. A user config file (json5) may be merged
underneath; the keys set here always win, and multicast scouting is forced off whatever the file says
(it would send traffic to the local network).

`lowlatency=True` sets `transport/unicast/lowlatency: true` together with `transport/unicast/qos/enabled: false`
(zenoh refuses lowlatency with QoS on). Measured in bench/bench_hop.py: it saves ~10-20 % per hop. With
QoS off, priorities are not honoured on the wire; nothing in rotorlink relies on them.

The low-latency transport writes to the socket inside the put and ignores congestion control: a reader that stops
reading holds the writer there. A wall-clock run therefore uses the queued transport (`lowlatency=False`), whose
per-link queues let a DROP put give up on a congested link after `wait_before_drop` (docs/reliability.md).
"""
from __future__ import annotations

import argparse
import json
import os
from typing import Sequence

import zenoh

UNIX_PREFIX = "unixsock-stream/"
TCP_PREFIX = "tcp/"
TLS_PREFIX = "tls/"
MAX_UNIX_PATH = 107  # sun_path is 108 bytes including the terminating NUL
# The queued transport's settings: room per link for a few ticks of bursts (a busy but healthy reader loses
# nothing), and the wait before a DROP put gives up on a full one (zenoh's default, stated).
QUEUED = {"transport/link/tx/queue/size/data": 16,
          "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 1000}  # us


def validate_endpoint(endpoint: str) -> str:
    """Return `endpoint` if it is `tcp/HOST:PORT`, `tls/HOST:PORT` or `unixsock-stream/PATH`; raise ValueError
    naming it otherwise."""
    ep = endpoint.strip()
    if ep.startswith(UNIX_PREFIX):
        path = ep[len(UNIX_PREFIX):]
        if not path:
            raise ValueError(f"invalid endpoint {endpoint!r}: empty unix socket path")
        if len(os.fsencode(path)) > MAX_UNIX_PATH:
            raise ValueError(f"invalid endpoint {endpoint!r}: unix socket path longer than {MAX_UNIX_PATH} bytes")
        if "#" in path or "?" in path:  # zenoh reads them as the start of the endpoint's config or metadata
            raise ValueError(f"invalid endpoint {endpoint!r}: '#' and '?' cannot appear in a unix socket path")
        return ep
    for prefix in (TCP_PREFIX, TLS_PREFIX):
        if not ep.startswith(prefix):
            continue
        hostport = ep[len(prefix):]
        host, sep, port = hostport.rpartition(":")
        if not sep or not host:
            raise ValueError(f"invalid endpoint {endpoint!r}: expected {prefix}HOST:PORT")
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"invalid endpoint {endpoint!r}: port {port!r} is not an integer in 0..65535")
        return ep
    raise ValueError(f"invalid endpoint {endpoint!r}: expected tcp/HOST:PORT, tls/HOST:PORT or unixsock-stream/PATH")


def build_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    lowlatency: bool = True,
    config_file: str | os.PathLike | None = None,
    connect_retry_ms: tuple[int, int] = (10, 200),
    extra: dict | None = None,
) -> zenoh.Config:
    """A peer-mode config. `extra` maps config paths to JSON-able values applied last (e.g. for benchmarks)."""
    listen = [validate_endpoint(e) for e in listen]
    connect = [validate_endpoint(e) for e in connect]
    overlap = set(listen) & set(connect)
    if overlap:
        raise ValueError(f"a session must not listen and connect on the same endpoint: {sorted(overlap)}")
    cfg = zenoh.Config.from_file(os.fspath(config_file)) if config_file else zenoh.Config()
    settings: dict = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        # Open at once: connections to peers not yet listening are retried in the background (connect/retry),
        # and the start-up barrier waits for them. Zenoh's default holds open() 500 ms for them.
        "scouting/delay": 0,
        "listen/endpoints": listen,
        "connect/endpoints": connect,
        # Peers start in any order: retry a missing listener quickly instead of the default 1 s..4 s backoff.
        "connect/retry": {"period_init_ms": connect_retry_ms[0], "period_max_ms": connect_retry_ms[1],
                          "period_increase_factor": 2},
        "transport/unicast/lowlatency": bool(lowlatency),
        "transport/unicast/qos/enabled": not lowlatency,
        **({} if lowlatency else QUEUED),
    }
    settings.update(extra or {})
    for path, value in settings.items():
        cfg.insert_json5(path, json.dumps(value))
    return cfg


def _endpoint_arg(value: str) -> str:
    try:
        return validate_endpoint(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add --listen/--connect ENDPOINT (repeatable) and --zenoh-config FILE to a service's parser."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[], type=_endpoint_arg,
                   help="endpoint to listen on (tcp/HOST:PORT or unixsock-stream/PATH); repeatable")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[], type=_endpoint_arg,
                   help="endpoint of a peer to connect to; repeatable")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="zenoh json5 config merged underneath the service's settings")
    g.add_argument("--no-lowlatency", dest="lowlatency", action="store_false",
                   help="use the default zenoh transport (QoS on) instead of lowlatency")
    g.add_argument("--auth-dir", metavar="DIR", default=None,
                   help="the run's credentials (the launcher's <out>/auth): authenticated peers, access control")
    g.add_argument("--tls-dir", metavar="DIR", default=None,
                   help="mutual TLS on tls/ endpoints: DIR/ca.pem, DIR/<service>.pem and .key "
                        "(python -m services.certs DIR); access control by certificate")
    return parser


def config_from_args(args: argparse.Namespace, name: str | None = None) -> zenoh.Config:
    """The service's config; with --auth-dir/--tls-dir it joins as identity `name` (services/mesh/security.py)."""
    from services.mesh import security

    if args.zenoh_config and not os.path.isfile(args.zenoh_config):
        raise ValueError(f"--zenoh-config {args.zenoh_config!r}: no such file")
    auth_dir, tls_dir = getattr(args, "auth_dir", None), getattr(args, "tls_dir", None)
    extra = security.settings(name or "", getattr(args, "run", ""), auth_dir=auth_dir, tls_dir=tls_dir,
                              connect=args.connect, listen=args.listen)
    return build_config(args.listen, args.connect, lowlatency=getattr(args, "lowlatency", True),
                        config_file=args.zenoh_config, extra=extra)


def endpoint_args(listen: Sequence[str], connect: Sequence[str]) -> list[str]:
    """The command-line arguments that reproduce these endpoints for a child service."""
    out: list[str] = []
    for e in listen:
        out += ["--listen", e]
    for e in connect:
        out += ["--connect", e]
    return out
