"""``active-caster compare``: several agents on the same seeded episodes, side by side.

::

    active-caster compare [--agents a,b,...] [--episodes N] [--seed S] [--out DIR] [--json]
                          [--workers K] [--env-config key=value ...]

Default agents: every registered controller (:func:`agents.registry.agent_names`; not the
``random`` reference driver, which ``--agents`` can name). The table (and
``--json``) is that of ``active-caster evaluate``; ``--out DIR`` also writes the files of
:mod:`train.comparison`, only once the whole comparison has succeeded.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from train.args import UsageError, progress_wanted
from train.commands.evaluate import add_run_arguments, settings


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``compare`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "compare", help="run several agents on the same episodes and compare them",
        description="Run agents on the same seeded ActiveCaster-v0 episodes and compare success, "
        "time to goal, final errors, wheel slip, internal force, energy and estimator error.",
    )
    parser.add_argument("--agents", metavar="A,B,...",
                        help="comma-separated agent names (default: every registered agent, "
                        "the resolved-rate controllers and the shipped policies)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="write the table and figures into DIR")
    add_run_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the comparison, write the files, print the report."""
    # the agents (numpy, gymnasium) and matplotlib load only when it runs: --help stays instant
    from agents.registry import agent_names
    from train.comparison import OUTPUT_FILES, comparison_files
    from train.evaluation import evaluate_agents, report
    from train.outputs import write_files

    names = ([n.strip() for n in args.agents.split(",")] if args.agents
             else list(agent_names(controllers=True)))
    if not all(names):
        raise UsageError(f"--agents: empty name in {args.agents!r}")
    if len(set(names)) != len(names):
        raise UsageError(f"--agents: a name is given twice in {args.agents!r}")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out: {args.out} exists and is not a folder")
    chosen = settings(args)
    results, summaries = evaluate_agents(names, chosen, progress_wanted(args.json))
    if args.out is not None:
        write_files(args.out, comparison_files(results, summaries, chosen.title))
    print(report(summaries, chosen, args.json))
    if args.out is not None and not args.json:
        print(f"\nwritten: {', '.join(str(args.out / name) for name in OUTPUT_FILES)}")
    return 0
