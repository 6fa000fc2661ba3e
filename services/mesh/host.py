"""`python -m services.mesh.host --group NAME --members a,b [service arguments]`: several services in one process.

The launcher starts a composed process with this command (option `processes`, services/processes.py). Every
member gets the same arguments a process of its own would get (the logger's `record` is added for it), and
runs its own body on its own shell; they share one zenoh session, joined as identity NAME, and one event loop
(services/mesh/shell.py, run_composed; docs/mesh.md, "Composed processes").
"""
from __future__ import annotations

import argparse
import importlib
import sys

from services import graph
from services.mesh.shell import Member, parser, run_composed


def member(name: str, argv: list[str]) -> Member:
    """A service's name, command line, body and kind, as its own `python -m` entry point would make them."""
    if name == "logger":
        from services.logger import service as logger

        p = argparse.ArgumentParser(prog="python -m services.logger")
        logger.register(p.add_subparsers())
        return Member(name, p.parse_args(["record", *argv]), logger.record, observer=True)
    module = importlib.import_module(f"services.{name}.service")
    return Member(name, parser(name, module.__doc__).parse_args(argv), module.body)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m services.mesh.host", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--group", required=True, help="the process's name and zenoh identity")
    p.add_argument("--members", required=True, help="its services, comma-separated")
    args, rest = p.parse_known_args(argv)
    names = args.members.split(",")
    unknown = [n for n in names if n not in graph.SERVICES]
    if unknown or len(set(names)) < 2:
        print(f"host: error: --members {args.members!r}: two or more of {', '.join(graph.SERVICES)}", file=sys.stderr)
        raise SystemExit(2)
    run_composed(args.group, [member(n, rest) for n in names])


if __name__ == "__main__":
    main()
