"""Argument handling shared by the command modules: the parser, the usage error and the option
types. Pure standard library, so that ``active-caster --help`` loads nothing else.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn


class UsageError(Exception):
    """A problem with what the user gave (file, value, combination): one line, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr and exit status 2, as the project's own:
    ``PROG: error: MESSAGE (see PROG --help)`` instead of the usage block and the message."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def number(low: float, high: float = math.inf, unit: str = "", *,
           open_low: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[low, high]`` (``(low, high]`` if ``open_low``)."""
    where = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if math.isinf(high) else ']'}"
    where += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        inside = value > low if open_low else value >= low
        if not (math.isfinite(value) and inside and value <= high):
            raise argparse.ArgumentTypeError(f"must be a number in {where}, got {text!r}")
        return value

    return parse


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``[low, high]``; ``1e6`` and ``100_000`` are accepted."""
    where = f"in [{low}, {high}]" if high is not None else f">= {low}"

    def parse(text: str) -> int:
        try:
            value = float(text.replace("_", ""))
        except ValueError:
            value = math.nan
        if not (value.is_integer() and value >= low and (high is None or value <= high)):
            raise argparse.ArgumentTypeError(f"must be an integer {where}, got {text!r}")
        return int(value)

    return parse


def parse_env_config(items: Sequence[str], option: str = "--env-config") -> dict[str, Any]:
    """``key=value`` strings -> settings; a value is JSON when it parses, a string otherwise
    (``n_casters=6``, ``goal_distance=[0.2,0.5]``, ``shape_seed=null``, ``shape=table``).
    ``option``: the command-line option they came from, for the errors.

    Raises:
        UsageError: an item without ``=``, or a key given twice.
    """
    settings: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"{option}: expected KEY=VALUE, got {item!r}")
        if key in settings:
            raise UsageError(f"{option}: {key} given twice")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        settings[key] = tuple(value) if isinstance(value, list) else value
    return settings


def add_env_config(parser: argparse.ArgumentParser) -> None:
    """``--env-config KEY=VALUE ...``: :class:`~caster_env.config.EnvConfig` fields."""
    parser.add_argument("--env-config", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="env settings (EnvConfig fields)")


def command_line() -> str:
    """This process's command line, as a shell would run it again."""
    argv = list(sys.argv)
    if argv and argv[0].endswith(".py"):
        argv.insert(0, sys.executable)
    return shlex.join(argv)


def progress_wanted(as_json: bool = False) -> bool:
    """Whether to draw progress bars: on a terminal, and not for a JSON-only output."""
    return not as_json and sys.stderr.isatty()


def check_out_folder(out: Path, option: str = "--out") -> None:
    """Refuse, before any work, an output folder that cannot become a writable folder.

    Raises:
        UsageError: ``out`` is a file, lies under a file, or its nearest existing folder refuses
            a new file (tried with a temporary file, removed at once).
    """
    if out.exists() and not out.is_dir():
        raise UsageError(f"{option} {out} exists and is not a folder")
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {out}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {out}: cannot write in {existing} ({exc.strerror})") from None
