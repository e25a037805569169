"""The ``active-caster`` console script: one sub-command per module listed in SUBCOMMANDS.

Each sub-command module exposes ``add_parser(subparsers)``, which registers its arguments and sets
``func`` (called with the parsed namespace, returning the exit status). Heavy imports stay inside
``func`` so that ``active-caster --help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

SUBCOMMANDS: dict[str, str] = {
    "calibrate": "train.calibrate_cmd",
    "bench": "train.bench",
    "record": "train.record_cmd",
    "evaluate": "train.evaluate_cmd",
    "compare": "train.compare_cmd",
    "train": "train.train_cmd",
    "demo": "train.demo",
}


class UsageError(Exception):
    """A problem with what the user gave (file, value, combination): one line, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr and exit status 2, as the project's own:
    ``PROG: error: MESSAGE (see PROG --help)`` instead of the usage block and the message."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="active-caster",
        description="Find where active casters sit under an object, and drive it.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS.values():
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"active-caster {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"active-caster {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
