"""The ``active-caster`` console script: one sub-command per module of :mod:`train.commands`.

Each command module exposes ``add_parser(subparsers)``, which registers its arguments and sets
``func`` (called with the parsed namespace, returning the exit status). A command's library code
is imported only when it runs, so that ``active-caster --help`` is instant.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from train.args import OneLineParser, UsageError
from train.commands import COMMANDS


def build_parser() -> OneLineParser:
    """The parser of every command."""
    parser = OneLineParser(
        prog="active-caster",
        description="Find where active casters sit under an object, and drive it.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command; its exit status: 2 for a usage error (one line on stderr), 130 on Ctrl-C,
    0 after ``--help``."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse's own exit: --help, or a bad argument (one line)
        return exc.code if isinstance(exc.code, int) else 2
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
