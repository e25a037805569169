"""``active-caster train``: train a Stable-Baselines3 agent on ``ActiveCaster-v0``, or resume a run.

::

    active-caster train --algo ppo|sac [--timesteps T] [--config FILE.yaml]
                        [--env-config key=value ...] [--n-envs K] [--seed S] [--out DIR]
                        [--residual SCALE] [--vec-env native|processes]
    active-caster train --resume DIR [--timesteps T]

Hyperparameters come from ``agents/hyperparams/ALGO.yaml`` unless ``--config`` names another
file (layout: :mod:`agents.hyperparams`); ``--residual SCALE`` trains a correction of that scale
(a fraction of the action box) on top of the resolved-rate controller (:mod:`agents.residual`;
default: the file's ``residual``, 0 = none). The run folder (default
``runs/ALGO-MODE-seedS-TIME``) is that of :mod:`agents.run_folder`, with ``learning_curve.png``
(:mod:`train.curves`). ``--resume DIR`` continues a run from its last checkpoint with the run's
own config (an option that conflicts with it is an error); ``--timesteps`` then sets a new
target.

The K training envs run as ``ActiveCaster-v0``'s native vector env by default (all K worlds
stepped together in this process); ``--vec-env processes`` runs single envs in SB3's
``SubprocVecEnv`` instead (the same episodes, slower).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from train.args import add_env_config, command_line, integer, parse_env_config, progress_wanted


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``train`` on the ``active-caster`` command line."""
    parser = subparsers.add_parser(
        "train", help="train an RL agent (PPO or SAC) on ActiveCaster-v0, or resume a run",
        description="Train a Stable-Baselines3 agent on ActiveCaster-v0 with vectorised envs, "
        "normalisation, held-out evaluations (eval.csv) and checkpoints; --resume continues a "
        "killed run from its last checkpoint.",
    )
    parser.add_argument("--algo", metavar="ALGO", help="ppo or sac (required for a new run)")
    parser.add_argument("--timesteps", type=integer(0), metavar="T",
                        help="target env steps, all envs together (default: the file's "
                        "n_timesteps)")
    parser.add_argument("--config", type=Path, metavar="FILE.yaml",
                        help="hyperparameter file (default agents/hyperparams/ALGO.yaml)")
    add_env_config(parser)
    parser.add_argument("--n-envs", type=integer(0), metavar="K",
                        help="parallel training envs (default: the file's n_envs)")
    parser.add_argument("--vec-env", choices=("native", "processes"), default="native",
                        help="the K envs as the native vector env in this process (default), "
                        "or single envs in subprocesses")
    parser.add_argument("--seed", type=integer(0), metavar="S", help="seed of the run (default 0)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="new run folder (default runs/ALGO-MODE-seedS-TIME)")
    parser.add_argument("--resume", type=Path, metavar="DIR",
                        help="continue this run from its last checkpoint")
    parser.add_argument("--residual", type=float, metavar="SCALE",
                        help="learn a correction of this scale (fraction of the action box) to "
                        "the resolved-rate controller (default: the file's residual, 0 = none)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train (or resume) as the options say, then draw the learning curve."""
    # torch and Stable-Baselines3 load only when training: --help stays instant
    from agents.run_folder import read_eval
    from agents.training import train
    from train.curves import write_learning_curve

    summary = train(
        algo=args.algo, timesteps=args.timesteps, hyperparameters=args.config,
        env_config=parse_env_config(args.env_config), n_envs=args.n_envs, seed=args.seed,
        out=args.out, resume=args.resume, residual=args.residual, command=command_line(),
        progress=progress_wanted(), vectorization=args.vec_env)
    print(f"learning curve {write_learning_curve(summary.folder, read_eval(summary.folder))}")
    return 0
