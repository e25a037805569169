"""``active-caster train``: train a Stable-Baselines3 agent on ``ActiveCaster-v0``, or resume a run.

::

    active-caster train --algo ppo|sac [--timesteps T] [--config FILE.yaml]
                        [--env-config key=value ...] [--n-envs K] [--seed S] [--out DIR]
                        [--residual SCALE]
    active-caster train --resume DIR [--timesteps T]

Hyperparameters come from ``train/hyperparams/ALGO.yaml`` unless ``--config`` names another file
(layout: :mod:`agents.hyperparams`); ``--env-config`` sets :class:`~caster_env.config.EnvConfig`
fields as ``evaluate`` reads them (``action_mode=twist``); ``--residual SCALE`` trains a
correction of that scale (a fraction of the action box) on top of the resolved-rate controller
(:mod:`agents.residual`; default: the file's ``residual``, 0 = none). The run folder (default
``runs/ALGO-MODE-seedS-TIME``) keeps ``config.yml``, ``command.txt``, ``model.zip``,
``vecnormalize.pkl``, ``eval.csv``, ``checkpoints/`` and ``logs/`` (:mod:`agents.training`), and
``learning_curve.png`` (:mod:`train.curves`).
``--resume DIR`` continues a run from its last checkpoint with the run's own config (an option
that conflicts with it is an error); ``--timesteps`` then sets a new target.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import dataclass, field
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from train.evaluate_cmd import parse_env_config


def default_hyperparameters(algo: str) -> Traversable:
    """The packaged hyperparameter file of ``algo``: ``train/hyperparams/ALGO.yaml``."""
    return files("train.hyperparams") / f"{algo}.yaml"


@dataclass(frozen=True)
class TrainArgs:
    """The options of ``active-caster train`` (None: the run's or the file's value)."""

    algo: str | None = None
    timesteps: int | None = None
    config: Path | None = None
    env_config: dict[str, Any] = field(default_factory=dict)
    n_envs: int | None = None
    seed: int | None = None
    out: Path | None = None
    resume: Path | None = None
    residual: float | None = None
    command: str = ""
    progress: bool = False

    @classmethod
    def from_namespace(cls, args: argparse.Namespace) -> TrainArgs:
        """Typed options from the parsed command line (``--env-config`` parsed here)."""
        return cls(algo=args.algo, timesteps=args.timesteps, config=args.config,
                   env_config=parse_env_config(args.env_config), n_envs=args.n_envs,
                   seed=args.seed, out=args.out, resume=args.resume, residual=args.residual,
                   command=_command_line(),
                   progress=sys.stderr.isatty())


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``train`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "train", help="train an RL agent (PPO or SAC) on ActiveCaster-v0, or resume a run",
        description="Train a Stable-Baselines3 agent on ActiveCaster-v0 with vectorised envs, "
        "normalisation, held-out evaluations (eval.csv) and checkpoints; --resume continues a "
        "killed run from its last checkpoint.",
    )
    parser.add_argument("--algo", metavar="ALGO", help="ppo or sac (required for a new run)")
    parser.add_argument("--timesteps", type=_count, metavar="T",
                        help="target env steps, all envs together (default: the file's "
                        "n_timesteps)")
    parser.add_argument("--config", type=Path, metavar="FILE.yaml",
                        help="hyperparameter file (default train/hyperparams/ALGO.yaml)")
    parser.add_argument("--env-config", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="env settings (EnvConfig fields)")
    parser.add_argument("--n-envs", type=_count, metavar="K",
                        help="parallel training envs, subprocesses when K > 1 (default: the "
                        "file's n_envs)")
    parser.add_argument("--seed", type=_count, metavar="S", help="seed of the run (default 0)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="new run folder (default runs/ALGO-MODE-seedS-TIME)")
    parser.add_argument("--resume", type=Path, metavar="DIR",
                        help="continue this run from its last checkpoint")
    parser.add_argument("--residual", type=float, metavar="SCALE",
                        help="learn a correction of this scale (fraction of the action box) to "
                        "the resolved-rate controller (default: the file's residual, 0 = none)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train (or resume) as the options say."""
    from agents.run_folder import read_eval
    from agents.training import train
    from train.curves import write_learning_curve

    options = TrainArgs.from_namespace(args)
    summary = train(
        algo=options.algo, timesteps=options.timesteps, hyperparameters=options.config,
        default_hyperparameters=default_hyperparameters, env_config=options.env_config,
        n_envs=options.n_envs, seed=options.seed, out=options.out, resume=options.resume,
        residual=options.residual, command=options.command, progress=options.progress)
    print(f"learning curve {write_learning_curve(summary.folder, read_eval(summary.folder))}")
    return 0


def _command_line() -> str:
    """This process's command line, as a shell would run it again."""
    argv = list(sys.argv)
    if argv and argv[0].endswith(".py"):
        argv.insert(0, sys.executable)
    return shlex.join(argv)


def _count(text: str) -> int:
    """A non-negative integer; ``1e6`` and ``100_000`` are accepted."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not value.is_integer() or value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return int(value)
