"""``active-caster bench {estimators,faults,env,control,policies,online}``: the benchmarks
behind the targets.

Each target's options are registered here and its run is one call into :mod:`train.bench`; an
option not given takes the benchmark's own default (the library's, shown in ``--help``).
``active-caster bench`` with no target runs all of them in turn with their defaults. The exit
status is 1 when a target fails, 0 when all pass.
"""

from __future__ import annotations

import argparse
import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from estimation import defaults
from train.args import (
    OneLineParser,
    UsageError,
    integer,
    number,
    parse_env_config,
    progress_wanted,
)


def given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The options among ``names`` that were given (the others keep the library's default)."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _estimators(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    parser.add_argument("--seeds", type=integer(0), nargs="+", metavar="SEED",
                        help="log seeds (default: 0 1 2 3 4 5)")
    parser.add_argument("--casters", type=integer(1, defaults.MAX_CASTERS), nargs="+",
                        dest="n_casters", metavar="N", help="caster counts (default: 3 4 5 6)")
    parser.add_argument("--duration", type=number(5.0, defaults.MAX_LOG_DURATION, "s"),
                        metavar="S", help=f"log length [s] (default: {defaults.LOG_DURATION:g})")
    parser.add_argument("--trajectory", metavar="NAME",
                        help="twist profile of the logs: push-turning (default), swerving (the "
                        "same without the steady turn, which identifies the positions less), "
                        "semicircle or paper")
    parser.add_argument("--quick", action="store_true", help="one seed, N = 4: a smoke run")
    parser.add_argument("--json", type=Path, metavar="OUT.json",
                        help="also write the figures as JSON")

    return _log_bench("estimators", "run_estimator_bench",
                      ("seeds", "n_casters", "duration", "trajectory"))


def _faults(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    parser.add_argument("--seeds", type=integer(0), nargs="+", metavar="SEED",
                        help="log seeds (default: 0 1 2 3 4 5)")
    parser.add_argument("--casters", type=integer(1, defaults.MAX_CASTERS), dest="n_casters",
                        metavar="N", help="caster count (default: 4)")
    parser.add_argument("--duration", type=number(20.0, defaults.MAX_LOG_DURATION, "s"),
                        metavar="S", help="log length [s], at least 20 (default: 30)")
    parser.add_argument("--quick", action="store_true", help="one seed: a smoke run")
    parser.add_argument("--json", type=Path, metavar="OUT.json",
                        help="also write the figures as JSON")

    return _log_bench("faults", "run_fault_bench", ("seeds", "n_casters", "duration"))


def _log_bench(module: str, function: str,
               options: tuple[str, ...]) -> Callable[[argparse.Namespace], int]:
    """The run of a benchmark over simulated logs (``bench estimators``, ``bench faults``):
    ``train.bench.MODULE.FUNCTION`` with the options given, its report printed, its JSON
    written to ``--json``."""

    def run(args: argparse.Namespace) -> int:
        if args.json and not args.json.resolve().parent.is_dir():
            raise UsageError(f"--json {args.json}: folder {args.json.parent} does not exist")
        # the benchmarks' libraries (numpy, gymnasium, torch) load only when they run
        from train.bench import common
        from train.outputs import write_json

        bench = importlib.import_module(f"train.bench.{module}")
        summary = getattr(bench, function)(quick=args.quick, **given(args, *options))
        if args.json:
            write_json(args.json, summary)
        print(bench.format_report(summary))
        return common.status(summary)

    return run


def _env(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    parser.add_argument("--steps", type=integer(1),
                        help="single-env steps per measurement (default 5000)")
    parser.add_argument("--casters", type=integer(1, defaults.MAX_CASTERS), nargs="+",
                        help="the single env's numbers of casters (default: 1 4 8)")
    parser.add_argument("--envs", type=integer(1), nargs="+", metavar="K",
                        help="the native vector env's numbers of envs (default: 1 16 64 256)")
    parser.add_argument("--estimator", help="estimator inside the env (default: the default one)")
    parser.add_argument("--seed", type=integer(0), help="seed of resets and actions (default 0)")
    parser.add_argument("--ppo-timesteps", type=integer(0), metavar="T",
                        help="timesteps of each PPO throughput measurement (default 8192; "
                        "0: none)")
    parser.add_argument("--workers", type=integer(1), metavar="W",
                        help="processes of the scaling measurement (default 2; 1: none)")
    parser.add_argument("--rounds", type=integer(0), metavar="R",
                        help="rounds of the judged figures, each measured back to back; the "
                        "checks take the median of the rounds' ratios (default 3; 0: the "
                        "sweep's figures)")
    parser.add_argument("--profile", type=integer(1, defaults.MAX_CASTERS), metavar="N",
                        help="also profile the single env with N casters and the vector env, "
                        "and print where the time goes")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run: few steps, K = 1 and 4, no PPO, workers or rounds")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")

    def run(args: argparse.Namespace) -> int:
        from train.bench import common, env  # see _log_bench

        summary = env.run_env_bench(
            quick=args.quick, **given(args, "steps", "casters", "estimator", "seed", "profile",
                                      "envs", "ppo_timesteps", "workers", "rounds"))
        return common.print_bench(summary, args.json, env.format_report)

    return run


def _episode_options(parser: argparse.ArgumentParser, seed_note: str) -> None:
    """``--episodes``, ``--seed``, ``--workers``, ``--json`` of the benchmarks that run agents."""
    parser.add_argument("--episodes", type=integer(1), metavar="N",
                        help="episodes per agent (default 100)")
    parser.add_argument("--seed", type=integer(0), metavar="S",
                        help=f"episode seed (default {seed_note})")
    parser.add_argument("--workers", type=integer(1), default=min(2, os.cpu_count() or 1),
                        metavar="K", help="processes (default: up to 2)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")


def _agents(module: str, seed_note: str) -> Callable[[argparse.ArgumentParser], Callable]:
    """The target of a benchmark that runs agents: ``train.bench.MODULE`` (``bench control``,
    ``bench policies``), whose ``run_MODULE_bench`` takes the episode options."""

    def register(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
        _episode_options(parser, seed_note)

        def run(args: argparse.Namespace) -> int:
            bench = importlib.import_module(f"train.bench.{module}")  # see _log_bench
            summary = getattr(bench, f"run_{module}_bench")(
                workers=args.workers, progress=progress_wanted(args.json),
                **given(args, "episodes", "seed"))
            from train.bench.common import print_bench

            return print_bench(summary, args.json, bench.format_report)

        return run

    return register


def _online(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    parser.add_argument("--agents", metavar="A,B,...",
                        help="agents, comma-separated (default: resolved-rate/estimated, ppo, "
                        "ppo/residual-wheels, ppo/twist, ppo/wheels, random)")
    parser.add_argument("--estimator", help="the env's online estimator (default: the default "
                        "one)")
    parser.add_argument("--plot", type=Path, metavar="OUT.png",
                        help="also draw the error against time")
    parser.add_argument("--bound-model", nargs="+", default=[], metavar="KEY=VALUE",
                        help="SteeringModel fields of the steering bound, the side slips of the "
                        "world (default: the estimator's own model)")
    _episode_options(parser, "7: no test or tuning used it")

    def run(args: argparse.Namespace) -> int:
        if args.plot and not args.plot.resolve().parent.is_dir():
            raise UsageError(f"--plot {args.plot}: folder {args.plot.parent} does not exist")
        from train.bench import common, online  # see _log_bench

        options = given(args, "episodes", "seed", "estimator")
        if args.agents is not None:
            options["agents"] = [a.strip() for a in args.agents.split(",") if a.strip()]
            if not options["agents"]:
                raise UsageError("--agents: no agent named")
        bound_model = parse_env_config(args.bound_model, "--bound-model")
        try:
            online.steering_model(bound_model)
        except ValueError as exc:
            raise UsageError(f"--bound-model: {exc}") from None
        summary = online.run_online_bench(workers=args.workers,
                                          progress=progress_wanted(args.json),
                                          bound_model=bound_model, **options)
        if args.plot:
            online.plot(summary, str(args.plot))
        return common.print_bench(summary, args.json, online.format_report)

    return run


TARGETS: dict[str, tuple[Callable[[argparse.ArgumentParser], Callable], str]] = {
    "estimators": (_estimators, "accuracy vs CRLB, NEES and cost of every estimator"),
    "faults": (_faults, "every estimator under encoder faults, against clean"),
    "env": (_env, "ActiveCaster-v0 steps/s, native vector and single, PPO and process "
            "scaling, next to LunarLander-v3"),
    "control": (_agents("control", "0"), "resolved-rate with true, estimated, nominal kinematics"),
    "policies": (_agents("policies", "1: not the training evaluations' 0"),
                 "the shipped RL policies against resolved-rate/true"),
    "online": (_online, "the online estimate under every agent: error, NEES, worse than "
               "nominal"),
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench`` and its targets on the ``active-caster`` command line."""
    parser = subparsers.add_parser("bench", help="run the benchmarks",
                                   description=__doc__.splitlines()[0])
    targets = parser.add_subparsers(dest="target", metavar="TARGET")
    for name, (register, text) in TARGETS.items():
        target = targets.add_parser(name, help=text, description=text)
        target.set_defaults(func=register(target))
    parser.set_defaults(func=run_all)


def run_all(args: argparse.Namespace) -> int:
    """Every target with its defaults, in turn; the worst exit status."""
    status = 0
    for name, (register, _) in TARGETS.items():
        parser = OneLineParser(prog=f"active-caster bench {name}")
        run = register(parser)
        status = max(status, run(parser.parse_args([])))
    return status
