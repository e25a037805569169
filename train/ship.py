"""Copy a finished training run into the package as a shipped policy (a maintainer's tool).

::

    python -m train.ship RUN_FOLDER NAME      # NAME: a key of agents.registry.SHIPPED_POLICIES

writes ``agents/policies/FOLDER/``: ``model.zip`` with its optimiser's state dropped (a third of
the size; ``ALGO.load`` gives the optimiser a fresh one), the run's ``vecnormalize.pkl``,
``config.yml``, ``eval.csv``, ``learning_curve.png``, the hyperparameter file the run read as
``hyperparams.yaml``, and ``command.txt`` with the run's commands made portable (``active-caster``
for the program, that ``hyperparams.yaml`` for ``--config``, ``runs/FOLDER`` for ``--out``), so
that the last line of ``command.txt`` trains the policy again from a checkout.
"""

from __future__ import annotations

import shlex
import shutil
import sys
from pathlib import Path

import yaml
from stable_baselines3.common.base_class import BaseAlgorithm

from agents.hyperparams import ALGORITHMS
from agents.registry import MODEL_FILE, SHIPPED_POLICIES, VECNORMALIZE_FILE
from agents.run_folder import COMMAND_FILE, CONFIG_FILE, EVAL_FILE, RunConfig, read_eval
from train.args import OneLineParser
from train.curves import CURVE_FILE, write_learning_curve

POLICIES = Path(__file__).resolve().parents[1] / "agents" / "policies"
COPIED = (VECNORMALIZE_FILE, EVAL_FILE)
HYPERPARAMS_FILE = "hyperparams.yaml"


def ship(run: Path, name: str, policies: Path = POLICIES) -> Path:
    """Copy ``run`` as the shipped policy ``name``; the folder written.

    Raises:
        ValueError: an unknown name, or ``run`` is not a finished run folder.
    """
    if name not in SHIPPED_POLICIES:
        raise ValueError(f"unknown shipped policy {name!r}; known: {', '.join(SHIPPED_POLICIES)}")
    config = RunConfig.read(run)
    missing = [f for f in (MODEL_FILE, COMMAND_FILE, *COPIED) if not (run / f).is_file()]
    if missing:
        raise ValueError(f"{run}: not a finished run (no {missing[0]})")
    folder = SHIPPED_POLICIES[name][0]
    target = policies / folder
    target.mkdir(parents=True, exist_ok=True)
    model = ALGORITHMS[config.algo].load(run / MODEL_FILE, device="cpu")
    without_optimiser_state(model).save(target / MODEL_FILE)
    for file in COPIED:
        shutil.copyfile(run / file, target / file)
    hyperparams = Path(config.hyperparameters_file)
    # a run retrained from the shipped file itself reads it where it already is
    if hyperparams.is_file() and hyperparams.resolve() != (target / HYPERPARAMS_FILE).resolve():
        shutil.copyfile(hyperparams, target / HYPERPARAMS_FILE)
    doc = yaml.safe_load((run / CONFIG_FILE).read_text())
    doc["hyperparameters_file"] = HYPERPARAMS_FILE
    (target / CONFIG_FILE).write_text(yaml.safe_dump(doc, sort_keys=False))
    lines = (run / COMMAND_FILE).read_text().splitlines()
    config_path = f"agents/policies/{folder}/{HYPERPARAMS_FILE}"
    (target / COMMAND_FILE).write_text("".join(
        portable_command(line, config_path, f"runs/{folder}") + "\n" for line in lines))
    curve = write_learning_curve(run, read_eval(run))
    shutil.copyfile(curve, target / CURVE_FILE)
    return target


def without_optimiser_state(model: BaseAlgorithm) -> BaseAlgorithm:
    """``model`` with the running state of its optimisers cleared (what inference never reads)."""
    names, _ = model._get_torch_save_params()
    for attribute in names:
        obj = model
        for part in attribute.split("."):
            obj = getattr(obj, part)
        if hasattr(obj, "state") and hasattr(obj, "param_groups"):  # a torch optimiser
            obj.state.clear()
    return model


def portable_command(line: str, config: str, out: str) -> str:
    """A recorded ``active-caster train`` command line with no path of the machine it ran on:
    the program as ``active-caster``, ``--config`` as ``config``, ``--out`` as ``out``."""
    words = shlex.split(line)
    start = next((k for k, word in enumerate(words) if Path(word).name == "active-caster"
                  or word.endswith("train.cli")), 0)
    words = ["active-caster", *words[start + 1:]]
    for option, value in (("--config", config), ("--out", out), ("--resume", out)):
        if option in words[:-1]:
            words[words.index(option) + 1] = value
    return shlex.join(words)


def main(argv: list[str] | None = None) -> int:
    """Run as ``python -m train.ship RUN NAME``."""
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
