"""``active-caster bench {estimators,faults,env,control,policies}``: the benchmarks behind the
targets.

Each benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``; this module only
dispatches, so ``active-caster bench`` with no target runs all of them in turn.
"""

from __future__ import annotations

import argparse
import importlib

from train.cli import OneLineParser

BENCHMARKS: dict[str, tuple[str, str]] = {
    "estimators": ("train.bench_estimators", "accuracy vs CRLB, NEES and cost of every estimator"),
    "faults": ("train.bench_faults", "every estimator under encoder faults, against clean"),
    "env": ("train.bench_env", "ActiveCaster-v0 steps/s for N = 1, 4, 8 next to LunarLander-v3"),
    "control": ("train.bench_control", "resolved-rate with true, estimated, nominal kinematics"),
    "policies": ("train.bench_policies", "the shipped RL policies against resolved-rate/true"),
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench", help="run the benchmarks", description=__doc__.splitlines()[0]
    )
    targets = parser.add_subparsers(dest="target", metavar="TARGET")
    for name, (module, text) in BENCHMARKS.items():
        target = targets.add_parser(name, help=text, description=text)
        importlib.import_module(module).add_arguments(target)
        target.set_defaults(func=importlib.import_module(module).run)
    parser.set_defaults(func=_run_all)


def _run_all(args: argparse.Namespace) -> int:
    status = 0
    for name, (module, _) in BENCHMARKS.items():
        sub = OneLineParser(prog=f"active-caster bench {name}")
        importlib.import_module(module).add_arguments(sub)
        status = max(status, int(importlib.import_module(module).run(sub.parse_args([])) or 0))
    return status
