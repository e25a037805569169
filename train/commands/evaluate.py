"""``active-caster evaluate``: run one agent on seeded episodes and report its metrics.

::

    active-caster evaluate --agent NAME [--episodes N] [--seed S] [--json] [--workers K]
                           [--env-config key=value ...]

``NAME`` is a registered agent (``resolved-rate/true``, ``resolved-rate/estimated``,
``resolved-rate/nominal``, ...) or the path of an SB3 ``.zip``. ``--env-config`` sets
:class:`~caster_env.config.EnvConfig` fields (:func:`train.args.parse_env_config`). ``--json``
prints the document of :mod:`train.evaluation`.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from train.args import add_env_config, integer, parse_env_config, progress_wanted

if TYPE_CHECKING:
    from train.evaluation import EvaluationSettings

DEFAULT_EPISODES = 20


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
    """The options ``evaluate`` and ``compare`` share (read by :func:`settings`)."""
    parser.add_argument("--episodes", type=integer(1), default=DEFAULT_EPISODES, metavar="N",
                        help=f"episodes per agent (default {DEFAULT_EPISODES})")
    parser.add_argument("--seed", type=integer(0), default=0, metavar="S",
                        help="seed of the episodes (default 0)")
    parser.add_argument("--workers", type=integer(1), default=1, metavar="K",
                        help="processes to run episodes in (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    add_env_config(parser)


def settings(args: argparse.Namespace) -> EvaluationSettings:
    """The shared options as :class:`train.evaluation.EvaluationSettings`."""
    from train.evaluation import EvaluationSettings  # numpy, gymnasium: only when a command runs

    return EvaluationSettings(episodes=args.episodes, seed=args.seed, workers=args.workers,
                              env_config=parse_env_config(args.env_config),
                              env_config_text=tuple(args.env_config))


def run(args: argparse.Namespace) -> int:
    """Evaluate the agent, print the report."""
    from train.evaluation import evaluate_agents, report  # see settings()

    chosen = settings(args)
    _, summaries = evaluate_agents([args.agent], chosen, progress_wanted(args.json))
    print(report(summaries, chosen, args.json))
    return 0
