"""Copy a finished training run into the package as a shipped policy (a maintainer's tool).

::

    python -m train.ship RUN_FOLDER NAME      # NAME: a key of agents.registry.SHIPPED_POLICIES

writes ``agents/policies/FOLDER/``: ``model.zip`` with the policy network only (no optimiser
state: a third of the size, and all :func:`agents.registry.load_policy` reads), the run's
``vecnormalize.pkl``, ``config.yml``, ``command.txt``, ``eval.csv``, ``learning_curve.png`` and the
hyperparameter file the run read, as ``hyperparams.yaml`` (so
``active-caster train --algo ALGO --config agents/policies/FOLDER/hyperparams.yaml`` with the
options of ``command.txt`` trains it again).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from agents.registry import MODEL_FILE, SHIPPED_POLICIES, VECNORMALIZE_FILE
from agents.run_folder import COMMAND_FILE, CONFIG_FILE, EVAL_FILE, RunConfig, read_eval
from train.cli import OneLineParser
from train.curves import CURVE_FILE, write_learning_curve

POLICIES = Path(__file__).resolve().parents[1] / "agents" / "policies"
COPIED = (VECNORMALIZE_FILE, CONFIG_FILE, COMMAND_FILE, EVAL_FILE)
HYPERPARAMS_FILE = "hyperparams.yaml"


def ship(run: Path, name: str, policies: Path = POLICIES) -> Path:
    """Copy ``run`` as the shipped policy ``name``; the folder written.

    Raises:
        ValueError: an unknown name, or ``run`` is not a finished run folder.
    """
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    if name not in SHIPPED_POLICIES:
        raise ValueError(f"unknown shipped policy {name!r}; known: {', '.join(SHIPPED_POLICIES)}")
    config = RunConfig.read(run)
    hyperparams = Path(config.hyperparameters_file)
    missing = [f for f in (MODEL_FILE, *COPIED) if not (run / f).is_file()]
    if missing:
        raise ValueError(f"{run}: not a finished run (no {missing[0]})")
    target = policies / SHIPPED_POLICIES[name][0]
    target.mkdir(parents=True, exist_ok=True)
    data, params, _ = load_from_zip_file(run / MODEL_FILE, device="cpu")
    save_to_zip_file(target / MODEL_FILE, data=data, params={"policy": params["policy"]})
    for file in COPIED:
        shutil.copyfile(run / file, target / file)
    if hyperparams.is_file():
        shutil.copyfile(hyperparams, target / HYPERPARAMS_FILE)
    curve = write_learning_curve(run, read_eval(run))
    shutil.copyfile(curve, target / CURVE_FILE)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m train.ship", description=__doc__)
    parser.add_argument("run", type=Path, help="a finished training run folder")
    parser.add_argument("name", help=f"one of {', '.join(SHIPPED_POLICIES)}")
    args = parser.parse_args(argv)
    try:
        print(ship(args.run, args.name))
    except ValueError as exc:
        print(f"train.ship: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
