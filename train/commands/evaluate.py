"""``active-caster evaluate``: run one agent on seeded episodes and report its metrics.

::

    active-caster evaluate --agent NAME [--episodes N] [--seed S] [--json] [--workers K]
                           [--env-config key=value ...]

``NAME`` is a registered agent (``resolved-rate/true``, ``resolved-rate/estimated``,
``resolved-rate/nominal``, ...) or the path of an SB3 ``.zip``. ``--env-config`` sets
:class:`~caster_env.config.EnvConfig` fields; a value is read as JSON when it parses
(``n_casters=6``, ``goal_distance=[0.2,0.5]``, ``shape_seed=null``) and as a string otherwise
(``shape=table``). ``--json`` prints ``{"episodes": n, "seed": s, "controllers": {name: metrics}}``
(SI units: m, rad, s, N, J; ``null`` for a time to goal without any success). The helpers here
are shared with ``active-caster compare``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from train.cli import UsageError

if TYPE_CHECKING:
    from agents.evaluation import EpisodeResult

DEFAULT_EPISODES = 20

# metric -> (column title, factor from SI, format) of the human-readable tables
COLUMNS: dict[str, tuple[str, float, str]] = {
    "success_rate": ("success [%]", 100.0, "{:.1f}"),
    "mean_time_to_goal": ("time to goal [s]", 1.0, "{:.2f}"),
    "final_position_error": ("final position error [mm]", 1000.0, "{:.1f}"),
    "final_heading_error": ("final heading error [deg]", 180.0 / math.pi, "{:.2f}"),
    "mean_slip": ("slip [mm/s]", 1000.0, "{:.2f}"),
    "mean_internal_force": ("internal force [N]", 1.0, "{:.1f}"),
    "mean_energy": ("energy [J]", 1.0, "{:.1f}"),
    "final_estimator_error": ("estimator error [mm]", 1000.0, "{:.1f}"),
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``evaluate`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "evaluate", help="run one agent on seeded episodes and report its metrics",
        description="Run an agent on seeded ActiveCaster-v0 episodes: success rate, time to goal, "
        "final errors, wheel slip, internal force, motor energy and estimator error.",
    )
    parser.add_argument("--agent", required=True, metavar="NAME",
                        help="resolved-rate/true, resolved-rate/estimated, resolved-rate/nominal "
                        "or the path of an SB3 .zip")
    add_run_arguments(parser)
    parser.set_defaults(func=run)


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``evaluate`` and ``compare`` share (checked by :func:`run_settings`)."""
    parser.add_argument("--episodes", default=str(DEFAULT_EPISODES), metavar="N",
                        help=f"episodes per agent (default {DEFAULT_EPISODES})")
    parser.add_argument("--seed", default="0", metavar="S", help="seed of the episodes (default 0)")
    parser.add_argument("--workers", default="1", metavar="K",
                        help="processes to run episodes in (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--env-config", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="env settings (EnvConfig fields)")


def run(args: argparse.Namespace) -> int:
    """Check the arguments, evaluate the agent, print the report."""
    _, summaries = evaluate_agents([args.agent], args)
    print_report(summaries, args)
    return 0


def run_settings(args: argparse.Namespace) -> tuple[int, int, int, dict[str, Any]]:
    """``(episodes, seed, workers, env_config)`` from the shared options.

    Raises:
        UsageError: naming the option and the value.
    """
    episodes = _integer("--episodes", args.episodes, 1)
    seed = _integer("--seed", args.seed, 0)
    workers = _integer("--workers", args.workers, 1)
    return episodes, seed, workers, parse_env_config(args.env_config)


def parse_env_config(items: Sequence[str]) -> dict[str, Any]:
    """``key=value`` strings -> settings; a value is JSON when it parses, a string otherwise."""
    settings: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--env-config: expected KEY=VALUE, got {item!r}")
        if key in settings:
            raise UsageError(f"--env-config: {key} given twice")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        settings[key] = tuple(value) if isinstance(value, list) else value
    return settings


def evaluate_agents(
    names: Sequence[str], args: argparse.Namespace
) -> tuple[dict[str, list[EpisodeResult]], dict[str, dict[str, float]]]:
    """Run the agents as the shared options say: every episode's result and each agent's metrics
    (a progress bar on a terminal, unless ``--json``).

    Raises:
        UsageError, ValueError: a bad option, agent name or env setting, before any episode runs.
    """
    from agents.evaluation import evaluate, summarize

    episodes, seed, workers, env_config = run_settings(args)
    results = evaluate(names, episodes=episodes, seed=seed, env_config=env_config,
                       workers=workers, progress=not args.json and sys.stderr.isatty())
    return results, {name: summarize(runs) for name, runs in results.items()}


def to_json(summaries: Mapping[str, Mapping[str, float]], episodes: int, seed: int) -> dict:
    """The ``--json`` document (NaN -> null)."""
    controllers = {name: {k: (None if math.isnan(v) else v) for k, v in metrics.items()}
                   for name, metrics in summaries.items()}
    return {"episodes": episodes, "seed": seed, "controllers": controllers}


def format_table(summaries: Mapping[str, Mapping[str, float]], markdown: bool = False) -> str:
    """One row per agent, one column per metric, in readable units (aligned text or Markdown);
    NaN or None (a JSON document's null) shows as ``-``."""
    header = ["agent"] + [title for title, _, _ in COLUMNS.values()]
    rows = [[name] + ["-" if metrics[key] is None or math.isnan(metrics[key])
                      else fmt.format(metrics[key] * factor)
                      for key, (_, factor, fmt) in COLUMNS.items()]
            for name, metrics in summaries.items()]
    if markdown:
        lines = [header, ["---"] + ["---:"] * len(COLUMNS), *rows]
        return "\n".join("| " + " | ".join(line) + " |" for line in lines)
    widths = [max(len(line[j]) for line in [header, *rows]) for j in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) if j == 0 else cell.rjust(w)
                               for j, (cell, w) in enumerate(zip(line, widths, strict=True)))
                     for line in [header, *rows])


def title(args: argparse.Namespace) -> str:
    """One line naming what was run."""
    settings = " ".join(args.env_config)
    return (f"ActiveCaster-v0: {int(args.episodes)} episodes from seed {int(args.seed)}"
            + (f", env config {settings}" if settings else ""))


def print_report(summaries: Mapping[str, Mapping[str, float]], args: argparse.Namespace) -> None:
    """The JSON document (``--json``), or a title line and the table."""
    if args.json:
        doc = to_json(summaries, int(args.episodes), int(args.seed))
        print(json.dumps(doc, allow_nan=False))
        return
    print(title(args))
    print()
    print(format_table(summaries))


def _integer(option: str, text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise UsageError(f"{option} must be an integer >= {low}, got {text!r}") from None
    if value < low:
        raise UsageError(f"{option} must be an integer >= {low}, got {value}")
    return value
