"""The run folder of :mod:`agents.training`: its files, its config, its checkpoints.

::

    config.yml        algo, env id, seed, timesteps (the target), n_envs, the resolved env config
                      and hyperparameters (:class:`RunConfig`)
    command.txt       the command line, one line per start or resume
    model.zip         the final model, and vecnormalize.pkl its normalisation statistics (the pair
                      :func:`agents.registry.load_policy` reads)
    eval.csv          one row per evaluation on held-out episodes (:data:`EVAL_COLUMNS`)
    checkpoints/      steps_000050000/ model.zip, vecnormalize.pkl (the newest also the replay
                      buffer of an off-policy algorithm), each written whole or not at all
                      (:class:`Checkpoints`)
    logs/             from_000000000/ SB3's progress.csv and log.txt (TensorBoard events if
                      tensorboard is installed) and the evaluations' evaluations.npz, one
                      folder per start or resume

Files are replaced in one rename, so a killed run leaves each either as it was or complete.
"""

from __future__ import annotations

import csv
import os
import shutil
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import CheckpointCallback

import caster_env
from agents.hyperparams import YamlLoader, algorithm_kwargs
from agents.registry import MODEL_FILE, VECNORMALIZE_FILE
from agents.registry import RUN_CONFIG_FILE as CONFIG_FILE
from caster_env.config import EnvConfig

COMMAND_FILE = "command.txt"
EVAL_FILE = "eval.csv"
CHECKPOINTS = "checkpoints"
REPLAY_FILE = "replay_buffer.pkl"
EVAL_COLUMNS = ("timesteps", "mean_reward", "std_reward", "success_rate", "mean_episode_length",
                "mean_time_to_goal", "seconds")
"""eval.csv: timesteps done; episode return (mean, std); share of successes; episode length
[control steps]; time to goal over the successful episodes [s] (nan without any); wall time of
the learning so far [s], evaluations and checkpoints included, over all segments of a resumed run
(nan in rows of runs that did not record it)."""


@dataclass(frozen=True)
class RunConfig:
    """What a run is, as ``config.yml`` keeps it.

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        seed: the run's seed (SB3, the training envs, the evaluation episodes).
        timesteps: the training budget (target number of env steps, all envs together).
        n_envs: parallel training envs (subprocesses when > 1).
        env_config: the env of training and evaluation.
        hyperparameters: the resolved block of the hyperparameter file
            (:func:`agents.hyperparams.read_hyperparams`), without its budget keys.
        hyperparameters_file: where they were read from (for the record).
    """

    algo: str
    seed: int
    timesteps: int
    n_envs: int
    env_config: EnvConfig
    hyperparameters: dict[str, Any]
    hyperparameters_file: str
    env_id: str = caster_env.ENV_ID

    @property
    def residual(self) -> float:
        """The run's residual scale (:mod:`agents.residual`; 0: the policy acts alone, as in
        runs recorded before the key existed)."""
        return float(self.hyperparameters.get("residual", 0.0))

    def to_yaml(self) -> str:
        """The ``config.yml`` text (plain YAML: lists, numbers, strings)."""
        doc = {"algo": self.algo, "env_id": self.env_id, "seed": self.seed,
               "timesteps": self.timesteps, "n_envs": self.n_envs,
               "env_config": _plain(asdict(self.env_config)),
               "hyperparameters": _plain(self.hyperparameters),
               "hyperparameters_file": self.hyperparameters_file}
        return yaml.safe_dump(doc, sort_keys=False)

    @classmethod
    def read(cls, folder: Path) -> RunConfig:
        """The config of the run in ``folder``.

        Raises:
            ValueError: no readable ``config.yml`` there, or a field is missing or bad.
        """
        path = folder / CONFIG_FILE
        if not folder.is_dir() or not path.is_file():
            raise ValueError(f"{folder}: not a run folder (no {CONFIG_FILE})")
        try:
            doc = yaml.load(path.read_text(), Loader=YamlLoader)
            fields = {key: doc[key] for key in ("algo", "seed", "timesteps", "n_envs",
                                                 "hyperparameters", "hyperparameters_file")}
            run = cls(env_config=EnvConfig.from_mapping(doc["env_config"]), env_id=doc["env_id"],
                      **fields)
            algorithm_kwargs(run.algo, run.hyperparameters, str(path))
        except (yaml.YAMLError, TypeError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a run config ({one_line(exc)})") from None
        return run


def start_segment(folder: Path, run: RunConfig, start: int, command: str) -> bool:
    """Begin a run, or a resume from the checkpoint at ``start`` timesteps: write ``config.yml``,
    append ``command.txt``, cut ``eval.csv`` back to ``start``, drop what a killed checkpoint
    write left. True if the folder was created here."""
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    for partial in (folder / CHECKPOINTS).glob(".partial-*"):
        shutil.rmtree(partial)
    write_atomically(folder / CONFIG_FILE, run.to_yaml())
    with (folder / COMMAND_FILE).open("a") as file:
        file.write(command.rstrip("\n") + "\n")
    rows = [row for row in read_eval(folder) if int(row["timesteps"]) <= start]
    write_eval(folder, rows)
    return created


def latest_checkpoint(folder: Path) -> tuple[int, Path] | None:
    """``(timesteps, path)`` of the newest complete checkpoint of a run, or None."""
    found = [(int(p.name.removeprefix("steps_")), p) for p in (folder / CHECKPOINTS).glob("steps_*")
             if p.name.removeprefix("steps_").isdigit() and (p / MODEL_FILE).is_file()]
    return max(found) if found else None


class Checkpoints(CheckpointCallback):
    """SB3's ``CheckpointCallback`` (model, ``VecNormalize`` statistics, replay buffer) writing the
    run folder's layout: ``checkpoints/steps_T/`` is written beside as ``.partial-steps_T`` and
    renamed when whole, and only the newest checkpoint keeps its replay buffer. It saves at every
    call (its frequency is its caller's); :attr:`last` is the newest checkpoint's folder.

    Args:
        folder: the run folder.
    """

    _FILES = {"": MODEL_FILE, "vecnormalize_": VECNORMALIZE_FILE, "replay_buffer_": REPLAY_FILE}

    def __init__(self, folder: Path) -> None:
        super().__init__(save_freq=1, save_path=str(folder / CHECKPOINTS), name_prefix="steps",
                         save_replay_buffer=True, save_vecnormalize=True)
        self.root = folder / CHECKPOINTS
        self.last: Path | None = None
        self._partial = self.root

    def _checkpoint_path(self, checkpoint_type: str = "", extension: str = "") -> str:
        return str(self._partial / self._FILES[checkpoint_type])

    def _on_step(self) -> bool:
        final = self.root / f"steps_{self.num_timesteps:09d}"
        if not final.is_dir():
            self._partial = self.root / f".partial-{final.name}"
            shutil.rmtree(self._partial, ignore_errors=True)
            self._partial.mkdir(parents=True)
            super()._on_step()
            os.replace(self._partial, final)
            for old in self.root.glob(f"steps_*/{REPLAY_FILE}"):
                if old.parent != final:
                    old.unlink()
        self.last = final
        return True


def read_eval(folder: Path) -> list[dict[str, str]]:
    """The rows of a run's ``eval.csv`` as written (none if there is no file yet)."""
    path = folder / EVAL_FILE
    if not path.is_file():
        return []
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


def write_eval(folder: Path, rows: list[dict[str, str]]) -> None:
    """Replace a run's ``eval.csv`` by ``rows`` (values as text, :data:`EVAL_COLUMNS`)."""
    lines = [",".join(EVAL_COLUMNS)]
    lines += [",".join(row.get(k, "nan") for k in EVAL_COLUMNS) for row in rows]
    write_atomically(folder / EVAL_FILE, "\n".join(lines) + "\n")


def write_atomically(path: Path, data: str | bytes) -> None:
    """Replace ``path`` by ``data`` in one rename (a killed run leaves the old file or the new)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def _plain(value: Any) -> Any:
    """Tuples -> lists, recursively (what ``yaml.safe_dump`` writes)."""
    if isinstance(value, Mapping):
        return {key: _plain(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
