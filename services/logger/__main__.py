"""`python -m services.logger {info,recover,...}`. Add a command: write a module with
`register(subparsers)` that adds a subparser with `set_defaults(func=handler)`, `handler(args) -> int`,
and append it to COMMAND_MODULES."""
from __future__ import annotations

import argparse
import sys

from services import usage
from services.logger import replay, service, tools

COMMAND_MODULES = [
    tools,  # info, recover
    service,  # record (the logger service)
    replay,  # replay
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m services.logger", description="rotorlink MCAP log tools")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    return usage.run(command, argv)


def command(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    usage.exit_with(main())
